"""Benchmark: the input-space planner's Levenberg–Marquardt Jacobian, through the state sensitivity
(``input_space.residuals_jacobian``) against ``jax.jacfwd`` of the residuals, in one process.

Tasks: Fig. 4 (2 s, 16 bumps), the same ends in 1 s, and the Fig. 4 start's sine
0.1 rad at 0.5 Hz over 2 s with 25 bumps (the LM phase of a sine), each at the planner's loss step
(5e-4 s); then Fig. 4 vmapped over 4 lanes (``input_space.LM_LANES``). Each row: the median of
``--repeats`` jitted calls after one untimed call, both ways interleaved; the largest difference
of the two Jacobians relative to the largest entry.

    python scripts/bench_jacobian.py [--repeats 5] [--out data/bench_jacobian]
"""

from __future__ import annotations

import argparse
import contextlib

import jax
import jax.numpy as jnp

import dejax
from dejax import workspace
from dejax.planning import input_space

from _bench import interleaved_medians, write_outputs

jax.config.update("jax_enable_x64", True)


def cases(p):
    a, b = workspace.rest_pose(p, 1), workspace.rest_pose(p, -1)
    rest = input_space.InputSpaceConfig()
    sine = input_space.make_sine_task(p, a, jnp.array([0.0, 0.0, 0.3]), 0.1, 0.5, 2.0)
    for name, task, cfg, lanes in (("Fig. 4, 2 s, 16 bumps", input_space.make_task(p, a, b, 2.0), rest, 0),
                                   ("Fig. 4 ends, 1 s, 16 bumps", input_space.make_task(p, a, b, 1.0), rest, 0),
                                   ("sine, 2 s, 25 bumps", sine, rest._replace(basis=25), 0),
                                   ("Fig. 4, 2 s, 16 bumps, 4 lanes", input_space.make_task(p, a, b, 2.0), rest, 4)):
        yield name, task, cfg, lanes


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="timed calls per way")
    ap.add_argument("--out", default="data/bench_jacobian", help="output stem (.txt, .json)")
    args = ap.parse_args()
    p = dejax.Params()
    rows, lines = [], []
    for name, task, cfg, lanes in cases(p):
        steps = int(round(float(task.duration) / cfg.dt))
        theta = input_space.initial_theta(p, task, cfg) + 0.05

        def sens(th, task=task, cfg=cfg, steps=steps):
            return input_space.residuals_jacobian(p, task, th, cfg, steps)[0]

        def fwd(th, task=task, cfg=cfg, steps=steps):
            return jax.jacfwd(lambda t: input_space.residuals(p, task, t, cfg, steps)[0])(th)

        if lanes:
            theta = jnp.stack([theta + 0.01 * k for k in range(lanes)])
            sens, fwd = jax.vmap(sens), jax.vmap(fwd)
        sens, fwd = jax.jit(sens), jax.jit(fwd)
        j_s, j_f = jax.block_until_ready(sens(theta)), jax.block_until_ready(fwd(theta))
        err = float(jnp.abs(j_s - j_f).max() / jnp.abs(j_f).max())
        none = contextlib.nullcontext
        med, _ = interleaved_medians([("sensitivity", none, lambda: sens(theta)),
                                      ("jacfwd", none, lambda: fwd(theta))], args.repeats)
        row = {"case": name, "steps": steps, "coefficients": int(theta[0].size if lanes else theta.size),
               "sensitivity_ms": 1e3 * med["sensitivity"], "jacfwd_ms": 1e3 * med["jacfwd"],
               "ratio": med["jacfwd"] / med["sensitivity"], "rel_diff": err}
        rows.append(row)
        lines.append(f"{name:34s} {steps:6d} {row['coefficients']:4d} {row['sensitivity_ms']:10.1f} "
                     f"{row['jacfwd_ms']:10.1f} {row['ratio']:6.2f} {err:9.1e}")
        print(lines[-1], flush=True)  # the table so far
    head = [f"dejax bench_jacobian: LM Jacobian, state sensitivity vs jax.jacfwd (median of {args.repeats} calls)",
            f"{'case':34s} {'steps':>6s} {'2K':>4s} {'sens ms':>10s} {'jacfwd ms':>10s} {'ratio':>6s} {'rel diff':>9s}"]
    write_outputs(args.out, head + lines, rows)


if __name__ == "__main__":
    main()
