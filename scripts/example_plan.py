"""Research example: the public Python API, from two robots' workspaces to planned, tracked trajectories.

Copy and adapt. Nothing here touches a private name or reads back a file it
wrote: the workspaces stay in memory. It computes the workspace of the default
robot and of a stiffer variant on the paper's grid, plans a rest-to-rest move
and a sine on one side, plans a small batch, and saves the results with a
figure. About two minutes on a 2-core CPU.

Usage: python scripts/example_plan.py [--out DIR]
"""

import argparse
import dataclasses
import pathlib

import numpy as np

import dejax
from dejax import plots


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/example", help="output directory")
    out = pathlib.Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)

    robots = {"default": dejax.Params(),  # or dejax.load_params("my_robot.json")
              "stiffer": dataclasses.replace(dejax.Params(), E_beam=1.05 * dejax.Params().E_beam)}
    grid = dejax.Grid(200, 200, 400)  # the paper's (l1, l2, alpha) grid

    for name, p in robots.items():
        # Algorithm 1: every feasible equilibrium on the grid, in memory.
        ws = dejax.compute_workspace(p, grid)
        lo, hi = ws.alpha_range_deg()
        print(f"{name}: {len(ws)} feasible equilibria, alpha {lo:.2f} .. {hi:.2f} deg, "
              f"{int(ws.stable.sum())} stable")

        # Algorithm 2 on one side, planned by gradient refinement and tracked by PFL.
        move = dejax.plan(p, ws, dejax.Quintic(-24.0, -12.0, 1.5))
        swing = dejax.plan(p, ws, dejax.Sine(3.0, 1.0, 2.0, center=-18.0))
        for r in (move, swing):
            print(f"  {r.task.label}: success {r.success} ({r.planner}); {r.goal}")
            print(f"    u in [{float(np.min(r.plan.u)):.4f}, {float(np.max(r.plan.u)):.4f}] N, "
                  f"max closed-loop error {r.tracking_max:.2e}")
        move.save(out / f"{name}_move.h5")
        plots.plot_plan(move, out / f"{name}_move.png")

        # Many tasks at once: the band tasks are refined together in vmapped calls.
        batch = dejax.plan_batch(p, ws, [dejax.Quintic(-24.0, a, 1.0) for a in (-20.0, -16.0, -12.0)])
        print(f"  batch: {sum(r.success for r in batch)}/{len(batch)} succeeded")

        ws.save(out / f"{name}_workspace.h5")
    again = dejax.load_workspace(out / "default_workspace.h5", params=robots["default"])
    print(f"read back {len(again)} equilibria; wrote the files to {out}")


if __name__ == "__main__":
    main()
