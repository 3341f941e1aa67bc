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
    r.add_argument("--tune", nargs="?", type=int, const=12, default=None, metavar="ITER",
                   help="first re-tune the plan's feed-forward for the perturbed robots (robustness."
                        "tune_feedforward, ITER Adam steps, default 12) and judge the re-tuned plan; the "
                        "file's own plan is judged on the same draws for comparison, and R.h5 holds the "
                        "re-tuned plan and its TVLQR schedule (group /tuned)")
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
    if args.tune is not None and (args.controller != "tvlqr" or args.tune < 1):
        raise UserError(f"--tune {args.tune} re-tunes the plan for the TVLQR designed here: it needs "
                        "--controller tvlqr and at least 1 iteration")
    for v in args.sweep or ():
        if not (math.isfinite(v) and 0 <= v < 100):
            raise UserError(f"--sweep level {v!r} must be in [0, 100) %")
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
    tuned = None
    try:
        if args.tune is not None:
            tr = rb.tune_feedforward(tp.params, tp.plan, tp.task, setting=setting, iterations=args.tune,
                                     seed=args.seed + 1, parametrization=tp.parametrization,
                                     distribution=distribution, quiet=args.quiet)
            untuned = rb.robustness(tp.params, tp.plan, tp.task, samples=args.samples, setting=setting,
                                    seed=args.seed, distribution=distribution, parametrization=tp.parametrization)
            schedule = rb.design_for_task(tp.params, tr.plan, tp.task, setting=setting)
            tuned = (tr, schedule, untuned, tp.task, tp.parametrization)
        judged = tp.plan if tuned is None else tuned[0].plan
        q_end = None if tuned is None else tp.plan.q[-1]  # a re-tuned move is judged on the original end pose
        if tuned is not None and not tuned[0].kept:  # the plan as given: judged above on the same draws
            result = tuned[2]
        else:
            result = rb.robustness(tp.params, judged, tp.task, samples=args.samples, controller=kind,
                                   setting=setting, seed=args.seed, distribution=distribution, schedule=schedule,
                                   parametrization=tp.parametrization, q_end=q_end)
        if args.sweep:
            sweep = rb.mismatch_sweep(tp.params, judged, tp.task, [v / 100 for v in args.sweep], samples=64,
                                      controller=kind, setting=setting, seed=args.seed,
                                      parametrization=tp.parametrization, q_end=q_end)
            result = result._replace(sweep=sweep)
    except ValueError as exc:  # RateError, MismatchError, GoalError, ConfigError
        raise UserError(str(exc)) from None
    try:
        rio.write_robustness(args.out, result, source=str(args.trajectory), tuned=tuned)
    except io.FileError as exc:
        raise UserError(str(exc)) from None
    fig = pathlib.Path(args.out).with_suffix(".png")
    from ..plots._robustness import plot_robustness

    plot_robustness(result, fig, title=f"{pathlib.Path(args.trajectory).name}{' re-tuned' if tuned else ''}: {kind} at "
                                       f"{setting.rate_hz:g} Hz, {args.samples} samples")
    if not args.quiet:
        if tuned is not None:
            print(f"untuned plan: {summary_line(tuned[2])}")
            tr = tuned[0]
            batch = (f"batch with {tr.field} at its {'top' if tr.score > 0 else 'bottom'} end" if tr.field
                     else "random batch")
            check = "" if tr.screen_rates is None else (
                f"; on the screening's draws {100 * tr.screen_rates[0]:.1f} % -> {100 * tr.screen_rates[1]:.1f} %"
                + ("" if tr.kept else ", worse, so the file's own plan is kept"))
            print(f"re-tuned plan ({len(tr.loss) - 1} steps, {batch}, loss {tr.loss[0]:.3g} -> "
                  f"{tr.loss.min():.3g}{check}): ", end="")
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
