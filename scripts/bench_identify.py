"""Benchmark: a 6-parameter identification from 3000 samples, dejax against SciPy (and optimistix).

The problem is the example's (``scripts/identify_example.py``): 6 s at 500 Hz of random voltage
steps on a hidden robot (stiffness 5–6 % and damping ×1.25–1.5 off the defaults), 20 µm / 0.05°
noise, E_beam, C10, c_DE, d_x, d_y and d_alpha fitted from the defaults.

* dejax: ``identify.identify`` (host Levenberg–Marquardt, ``jax.jacfwd`` Jacobian); cold (first
  call, compiling) and warm (second call).
* SciPy: ``scipy.optimize.least_squares`` (``trf``, 2-point finite-difference Jacobian) on the same
  jitted primal residual (compiled before timing).
* optimistix: ``optimistix.least_squares`` with ``LevenbergMarquardt`` on the same residual, the
  whole loop jitted (``--no-optimistix`` skips it).

Run: ``python scripts/bench_identify.py [--repeat R] [--no-optimistix]``.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import least_squares

sys.path.insert(0, os.path.dirname(__file__))
from identify_example import FIT, NOISE, hidden_robot

import dejax  # noqa: F401
from dejax import identify, model
from dejax.identify import _fit, _simulate


def errors(values, hidden) -> str:
    return ", ".join(f"{n} {100 * (v / getattr(hidden, n) - 1):+.3f}%" for n, v in zip(FIT, values))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2, help="warm runs of each method (best is reported)")
    ap.add_argument("--no-optimistix", action="store_true")
    args = ap.parse_args(argv)
    hidden, start = hidden_robot(), model.Params()
    t = np.arange(3000) / 500.0
    v = identify.multistep_voltage(t, key=jax.random.PRNGKey(1), v_max=start.v_max)
    exp = identify.synthesize_experiment(hidden, t, v, noise_q=NOISE, key=jax.random.PRNGKey(101))
    print(f"# {datetime.date.today()}  {platform.machine()}, {os.cpu_count()} CPU cores, JAX {jax.__version__}, "
          f"{t.size} samples, {len(FIT)} parameters")
    rows = []

    t0 = time.perf_counter()
    res = identify.identify(exp, fit=FIT, params=start, quiet=True)
    cold = time.perf_counter() - t0
    warm = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        res = identify.identify(exp, fit=FIT, params=start, quiet=True)
        warm.append(time.perf_counter() - t0)
    rows.append(("dejax identify (LM, jacfwd)", cold, min(warm), res.iterations, res.evaluations,
                 float(res.cost_history[-1]), res.values))

    residual, _ = identify.residual_function(exp, fit=FIT, params=start)
    t0 = time.perf_counter()
    residual(np.zeros(len(FIT)))
    compile_r = time.perf_counter() - t0
    warm = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        sol = least_squares(residual, np.zeros(len(FIT)), jac="2-point", method="trf", ftol=1e-12, xtol=1e-10,
                            gtol=1e-12)
        warm.append(time.perf_counter() - t0)
    values = np.array([getattr(start, n) for n in FIT]) * np.exp(sol.x)
    rows.append(("scipy least_squares (trf, 2-point FD)", compile_r + warm[0], min(warm), sol.njev, sol.nfev,
                 float(sol.cost), values))

    for row in rows:
        print("# done:", row[0], f"cold {row[1]:.1f} s, warm {row[2]:.1f} s", flush=True)
    if not args.no_optimistix:
        import optimistix as optx

        names, fargs, static, _ = _fit._prepare(exp, FIT, start, None, "equilibrium", 1e-4)

        def fn(theta, a):
            p = _fit.with_log_params(a[0], names, theta)
            q_star = _simulate.newton_equilibrium(p, a[3][0], model.input_from_voltage(p, a[2][0]))
            return _fit._residual(theta, a[0], names, *a[1:], q_star, static["n_max"], static["uniform"],
                                  static["initial_state"])[0]

        solver = optx.LevenbergMarquardt(rtol=1e-10, atol=1e-10)

        @jax.jit
        def solve(y0, a):
            sol = optx.least_squares(fn, solver, y0, a, max_steps=100, throw=False)
            return sol.value, sol.stats["num_steps"]

        y0 = jnp.zeros(len(FIT))
        t0 = time.perf_counter()
        value, steps = jax.block_until_ready(solve(y0, fargs))
        cold = time.perf_counter() - t0
        warm = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            value, steps = jax.block_until_ready(solve(y0, fargs))
            warm.append(time.perf_counter() - t0)
        r = np.asarray(fn(value, fargs))
        values = np.array([getattr(start, n) for n in FIT]) * np.exp(np.asarray(value))
        rows.append(("optimistix LevenbergMarquardt (jitted)", cold, min(warm), int(steps), -1,
                     0.5 * float(r @ r), values))

    print("| method | cold [s] | warm [s] | steps | evaluations | final cost | recovery (fitted/hidden - 1) |")
    print("|---|---|---|---|---|---|---|")
    for name, c, w, it, ev, cost, vals in rows:
        print(f"| {name} | {c:.1f} | {w:.1f} | {it} | {ev if ev >= 0 else '-'} | {cost:.6f} | {errors(vals, hidden)} |")
    base = rows[0][2]
    for name, _, w, *_ in rows[1:]:
        print(f"warm time ratio {name} / dejax identify: {w / base:.2f}")
    fitp = res.fit_percent
    print(f"dejax FIT [%]: qx {fitp[0]:.2f}, qy {fitp[1]:.2f}, alpha {fitp[2]:.2f}; "
          f"rel. std errors: " + ", ".join(f"{n} {100 * s:.3g}%" for n, s in zip(FIT, res.rel_std_errors)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
