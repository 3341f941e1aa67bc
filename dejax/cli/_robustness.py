"""``dejax robustness``: Monte-Carlo success rate of a planned trajectory on perturbed, noisy, sampled robots."""

from __future__ import annotations

import math
import pathlib

from ._common import UserError


def register(subparsers) -> None:
    """Add the ``robustness`` command."""
    r = subparsers.add_parser(
        "robustness", help="Monte-Carlo success rate of a trajectory file on perturbed, noisy, sampled robots",
        description="Run N perturbed, noisy, sampled closed loops of a trajectory file's plan in one vmapped "
                    "call and judge each on the task's goal (arrival within 1 mm and 1 deg at rest, or alpha "
                    "within the sine tolerance, u in U). Defaults: the documented default setting (1 kHz, "
                    "noise 10 um / 0.05 deg, +-2 % stiffness, +-5 % mass and inertia, damping x[0.5, 2]).")
    r.add_argument("trajectory", help="trajectory file (dejax plan)")
    r.add_argument("--samples", type=int, default=256, help="Monte-Carlo samples N (default 256)")
    r.add_argument("--rate", type=float, default=None, help="controller rate [Hz] (default 1000)")
    r.add_argument("--mismatch", nargs="+", metavar="FIELD=+-PCT", default=None,
                   help="uniform mismatch per field in percent, e.g. E_beam=5 m=3 (replaces the default list)")
    r.add_argument("--mismatch-from", metavar="R_IDENT.h5", default=None,
                   help="draw the plants from an identification's parameter distribution instead")
    r.add_argument("--noise", type=float, default=None, metavar="M",
                   help="scale of the default measurement noise (10 um, 10 um, 0.05 deg); 0 for none")
    r.add_argument("--controller", choices=("tvlqr", "pfl", "stored"), default="tvlqr",
                   help="tvlqr (designed here), pfl (the paper's eq. 3, sampled) or stored (the file's "
                        "/controller gain schedule)")
    r.add_argument("--seed", type=int, default=0, help="seed of the plant draws and the noise")
    r.add_argument("--sweep", nargs="+", type=float, default=None, metavar="PCT",
                   help="also the success rate against the stiffness mismatch (E_beam, C10..C30) at these "
                        "levels [%%], with 64 samples each")
    r.add_argument("--out", required=True, help="output R.h5 (a figure R.png beside it)")
    r.add_argument("--quiet", action="store_true", help="no report on stdout")
    r.set_defaults(func=cmd_robustness)


def _setting(args):
    from .. import robustness as rb

    s = rb.DEFAULT_SETTING
    changes = {}
    if args.rate is not None:
        if not (math.isfinite(args.rate) and args.rate > 0):
            raise UserError(f"--rate {args.rate!r} must be a number > 0 Hz")
        changes["rate_hz"] = float(args.rate)
    if args.noise is not None:
        if not (math.isfinite(args.noise) and args.noise >= 0):
            raise UserError(f"--noise {args.noise!r} must be a number >= 0")
        changes["noise_std"] = tuple(args.noise * v for v in s.noise_std)
    try:
        if args.mismatch is not None:
            changes["mismatch"] = rb.parse_mismatch(args.mismatch)
        return s.replace(**changes)
    except rb.MismatchError as exc:
        raise UserError(str(exc)) from None


def cmd_robustness(args) -> int:
    from .. import io
    from .. import robustness as rb
    from ..io import _robustness as rio

    if args.samples < 1:
        raise UserError(f"--samples {args.samples} must be >= 1")
    setting = _setting(args)
    try:
        io.check_writable(args.out)
        tp = rio.read_plan(args.trajectory)
        schedule = rio.read_controller(args.trajectory) if args.controller == "stored" else None
        distribution = None
        if args.mismatch_from is not None:
            try:
                from ..io._identify import read_parameter_distribution
            except ImportError:
                raise UserError("--mismatch-from needs the identification package (dejax.identify)") from None
            try:
                distribution = read_parameter_distribution(args.mismatch_from)
            except ValueError as exc:  # ReportFileError: an unreadable or inconsistent report
                raise UserError(f"--mismatch-from: {exc}") from None
    except io.FileError as exc:
        raise UserError(str(exc)) from None
    if schedule is not None and args.rate is None:
        setting = setting.replace(rate_hz=schedule.rate_hz)
    kind = "tvlqr" if args.controller == "stored" else args.controller
    try:
        result = rb.robustness(tp.params, tp.plan, tp.task, samples=args.samples, controller=kind, setting=setting,
                               seed=args.seed, distribution=distribution, schedule=schedule,
                               parametrization=tp.parametrization)
        if args.sweep:
            for v in args.sweep:
                if not (math.isfinite(v) and 0 <= v < 100):
                    raise UserError(f"--sweep level {v!r} must be in [0, 100) %")
            sweep = rb.mismatch_sweep(tp.params, tp.plan, tp.task, [v / 100 for v in args.sweep], samples=64,
                                      controller=kind, setting=setting, seed=args.seed,
                                      parametrization=tp.parametrization)
            result = result._replace(sweep=sweep)
    except ValueError as exc:  # RateError, MismatchError, GoalError, ConfigError
        raise UserError(str(exc)) from None
    try:
        rio.write_robustness(args.out, result, source=str(args.trajectory))
    except io.FileError as exc:
        raise UserError(str(exc)) from None
    fig = pathlib.Path(args.out).with_suffix(".png")
    from ..plots._robustness import plot_robustness

    plot_robustness(result, fig, title=f"{pathlib.Path(args.trajectory).name}: {kind} at "
                                       f"{setting.rate_hz:g} Hz, {args.samples} samples")
    if not args.quiet:
        print(summary_line(result))
        print(f"wrote {args.out} and {fig}")
    return 0


def summary_line(result) -> str:
    """One line: the success rate and the worst errors."""
    import numpy as np

    e = result.errors
    if result.goal["kind"] == "rest":
        detail = (f"95th pct end error {1e3 * np.percentile(np.maximum(e['qx_end'], e['qy_end']), 95):.3f} mm, "
                  f"{np.degrees(np.percentile(e['alpha_end'], 95)):.3f} deg")
    else:
        detail = f"95th pct alpha tracking error {np.degrees(np.percentile(e['alpha_track'], 95)):.3f} deg"
    return (f"{result.controller} at {result.setting.rate_hz:g} Hz: success {100 * result.success_rate:.1f} % of "
            f"{len(result.success)} samples; {detail}; saturated {100 * float(np.mean(result.saturated_share)):.2f} %"
            " of samples")
