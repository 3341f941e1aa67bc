"""Identify a robot from a synthetic experiment, then use the identified model on it.

1. A "hidden" robot differs from the built-in defaults: stiffness (E_beam, C10) by 5–6 % and
   damping (c_DE, d_x, d_y, d_alpha) by ×1.25–1.5. Its parameters are never shown to the fit.
2. An experiment on it: 6 s of random voltage steps at 500 Hz from rest at 0 V, with sensor
   noise of 20 µm (qx, qy) and 0.05° (α), written as CSV like a lab's record.
3. ``dejax identify`` (here the Python API) fits the six parameters from the defaults, writes
   FIT.json, the report R.h5 and the figure R.png.
4. A move planned with each model — the static inputs that hold a target tilt, with only DEA 2
   active — is run on the hidden robot from its 0 V rest pose; the arrival error shows what
   the identified model buys over the defaults.

Run: ``python scripts/identify_example.py [--out DIR] [--quick]`` (``--quick``: 2 s record).
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import brentq

from dejax import identify, model, simulate
from dejax.io._experiment import read_experiment, write_experiment
from dejax.io._identify import (
    read_parameter_distribution,
    write_fit_params,
    write_report,
)
from dejax.plots._identify import plot_identification

FIT = ("E_beam", "C10", "c_DE", "d_x", "d_y", "d_alpha")
NOISE = (20e-6, 20e-6, math.radians(0.05))
TARGETS_DEG = (-20.0, -15.0, -10.0)


def hidden_robot() -> model.Params:
    p = model.Params()
    return dataclasses.replace(p, E_beam=p.E_beam * 1.055, C10=p.C10 * 0.94, c_DE=p.c_DE * 1.5,
                               d_x=p.d_x * 1.25, d_y=p.d_y * 1.4, d_alpha=p.d_alpha * 1.3)


def rest(p: model.Params) -> np.ndarray:
    """The 0 V rest pose with qx > 0 (α ≈ −24°)."""
    return np.asarray(_equilibrium(p, jnp.array([0.4 * p.Lb, 0.9 * p.Lb, -0.42]), jnp.zeros(2)))


def plan_static_move(p: model.Params, alpha_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """The move's plan with model ``p``: the target equilibrium with tilt ``alpha_deg`` under
    ``u = (0, u2)`` and that input, ``model.static_input`` at the target [N]."""
    q = rest(p)
    target = math.radians(alpha_deg)
    grid = np.linspace(0.0, 0.6 * float(p.u_max), 61)
    for lo, hi in itertools.pairwise(grid):  # continuation in u2 from the rest pose, to the first crossing
        q_hi = np.asarray(_equilibrium(p, jnp.asarray(q), jnp.array([0.0, hi])))
        if q_hi[2] >= target:
            break
        q = q_hi
    else:
        raise ValueError(f"no tilt {alpha_deg} deg with u2 <= 0.6 u_max")
    guess = jnp.asarray(q)

    def eq(u2):
        return _equilibrium(p, guess, jnp.array([0.0, u2]))

    u2 = brentq(lambda u2: float(eq(u2)[2]) - target, lo, hi, xtol=1e-14)
    q_target = np.asarray(eq(u2))
    return q_target, np.asarray(model.static_input(p, jnp.asarray(q_target)))


def run_on_robot(robot: model.Params, u: np.ndarray, seconds: float = 3.0) -> np.ndarray:
    """Hold ``u`` on the robot from its 0 V rest pose; the pose after ``seconds``."""
    steps = round(seconds / simulate.DEFAULT_DT)
    roll = _open_loop(robot, jnp.asarray(rest(robot)), jnp.zeros(3), jnp.tile(jnp.asarray(u), (steps, 1)))
    return np.asarray(roll.q[-1])


_open_loop = jax.jit(simulate.open_loop)
_equilibrium = jax.jit(identify.equilibrium)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/identify_example", help="output folder")
    ap.add_argument("--quick", action="store_true", help="a 2 s record instead of 6 s")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    hidden, start = hidden_robot(), model.Params()

    # 2. the experiment
    t = np.arange(1000 if args.quick else 3000) / 500.0
    v = identify.multistep_voltage(t, key=jax.random.PRNGKey(args.seed), v_max=start.v_max)
    exp = identify.synthesize_experiment(hidden, t, v, noise_q=NOISE, key=jax.random.PRNGKey(args.seed + 100))
    data = out / "experiment.csv"
    write_experiment(data, exp)
    exp = read_experiment(data, v_max=start.v_max)
    print(f"experiment: {t.size} samples over {t[-1]:.2f} s, alpha {np.degrees(exp.q[:, 2]).min():.1f} .. "
          f"{np.degrees(exp.q[:, 2]).max():.1f} deg -> {data}")

    # 3. identification from the defaults
    t0 = time.perf_counter()
    res = identify.identify(exp, fit=FIT, params=start)
    wall = time.perf_counter() - t0
    write_fit_params(out / "FIT.json", res.params)
    plot_identification(exp.t, exp.q, res.q, out / "R.png", voltage=exp.voltage, fit_percent=res.fit_percent,
                        title="synthetic experiment: measured and simulated q(t)")
    write_report(out / "R.h5", res, exp, data=str(data), figure="R.png", initial_state="equilibrium")
    print(identify.summary(res))
    print(f"identification took {wall:.1f} s (including compilation)")
    print(f"\n{'parameter':>10s} {'hidden':>12s} {'fitted':>12s} {'error':>9s} {'std error':>10s} {'error/SE':>8s}")
    for i, n in enumerate(FIT):
        true = getattr(hidden, n)
        err = res.values[i] / true - 1
        print(f"{n:>10s} {true:12.6g} {res.values[i]:12.6g} {100 * err:8.4f}% {100 * res.rel_std_errors[i]:9.4f}% "
              f"{math.log(res.values[i] / true) / res.rel_std_errors[i]:8.2f}")
    print("correlations:")
    for i, a in enumerate(FIT):
        print(f"{a:>10s} " + " ".join(f"{res.correlation[i, j]:+6.3f}" for j in range(len(FIT))))
    dist = read_parameter_distribution(out / "R.h5")
    print(f"distribution read back from R.h5: {dist.names}, log-std "
          + ", ".join(f"{s:.2e}" for s in np.sqrt(np.diag(dist.cov_log))))

    # 4. plan a move with each model and run it on the hidden robot
    fitted = model.load_params(out / "FIT.json")
    print("\nstatic moves from the 0 V rest pose, run on the hidden robot for 3 s (only DEA 2 active):")
    print(f"{'target':>8s} {'model':>10s} {'u2 [N]':>8s} {'|d alpha| [deg]':>15s} {'|d qx| [um]':>11s} "
          f"{'|d qy| [um]':>11s}")
    for a in TARGETS_DEG:
        for label, p in (("defaults", start), ("identified", fitted)):
            q_target, u = plan_static_move(p, a)
            q_end = run_on_robot(hidden, u)
            d = np.abs(q_end - q_target)
            print(f"{a:8.1f} {label:>10s} {u[1]:8.4f} {math.degrees(d[2]):15.4f} {1e6 * d[0]:11.1f} {1e6 * d[1]:11.1f}")
    print(f"\nwrote {data}, {out / 'FIT.json'}, {out / 'R.h5'}, {out / 'R.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
