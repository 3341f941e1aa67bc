"""Research example: the Python API from workspace to a planned, tracked trajectory.

Copy and adapt. It builds the workspace on the paper's grid (≈ 6 s), plans a
quintic move within one side with the paper's Algorithm 2, tracks it with
the PFL controller in closed loop, and saves a figure.

Usage: python scripts/example_plan.py [--out DIR]
"""

import argparse
import pathlib

import numpy as np

import dejax
from dejax import control, io, planning, plots, simulate, workspace


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/example", help="output directory")
    out = pathlib.Path(ap.parse_args().out)
    out.mkdir(parents=True, exist_ok=True)

    p = dejax.Params()  # or dejax.load_params("my_robot.json")

    # Algorithm 1: every feasible equilibrium on the (l1, l2, alpha) grid.
    io.stream_workspace(out / "workspace.h5", p, workspace.Grid(200, 200, 400), quiet=True)
    ws = io.read_workspace(out / "workspace.h5")

    # Start and end: stable equilibria on the qx > 0 side.
    q_start = planning.nearest_equilibrium(ws["q"], ws["stable"], np.radians(-24.0))
    q_end = planning.nearest_equilibrium(ws["q"], ws["stable"], np.radians(-12.0))

    # Algorithm 2, band parametrization, step by step: the band's exact
    # centreline between the two stations (qx), pinned onto both ends; qy and
    # alpha walk along it with a quintic station x(t); qx from the zero dynamics.
    T, dt = 1.5, simulate.DEFAULT_DT
    lo, hi = sorted((q_start[0], q_end[0]))
    band = planning.fit_band(p, ws["q"], ws["u"], lo, hi)
    pins = planning.pin_band(band, np.stack([q_start, q_end]), width=min(planning.PIN_WIDTH, (hi - lo) / 4))
    station = planning.quintic(q_start[0], q_end[0], T)
    plan = planning.plan_band(p, band, pins, station, lambda t: 0.0 * t, q_start[0], T, dt)
    report = planning.feasibility(p, plan)
    print(f"feasible: {bool(report.feasible)}, u in [{float(report.u_min):.4f}, {float(report.u_max):.4f}] N "
          f"(u_max = {float(p.u_max):.4f} N)")

    # Track za*(t) with eq. (3), saturation on, from the start equilibrium.
    cl = simulate.closed_loop(p, control.Gains(kp=100.0, kd=10.0), plan.q[0], plan.qd[0], plan.ref, dt)
    err = np.abs(np.asarray(cl.q - plan.q)).max()
    print(f"max closed-loop task-space error: {err:.2e}")

    # The same in one call (with the paper's random retry), and a figure;
    # parametrization="paper" gives the paper's qy = P10(alpha) instead.
    r = planning.run_task(p, ws["q"], ws["u"], ws["stable"], "quintic", q_start[2], q_end[2], T)
    plots.plot_trajectory(r, p, out / "example_plan.png", title="quintic -24 -> -12 deg, 1.5 s (band)")
    print(f"wrote {out / 'example_plan.png'}")


if __name__ == "__main__":
    main()
