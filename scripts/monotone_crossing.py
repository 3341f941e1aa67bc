"""Research: can α be monotone on a feasible crossing? (docs/algorithms.md)

Plans the Fig. 4 crossing (0 V pose at −24.27° to the one at +24.27°, 2 s) in
input space (``dejax.crossing``), first without any monotonicity term, then
continues from that solution with an increasing penalty on α moving
backwards (``w_monotone``). For each stage it prints whether the plan
arrives at q_end at rest (``input_space.arrived``), whether the stage met its
goal (arrived, and α moving backwards by at most ``--backwards-tol``), how far α moves backwards in total [deg], the
input range and the closed-loop tracking error, and saves a figure of α(t)
and u(t) for every stage.

    python scripts/monotone_crossing.py [--out data/monotone_crossing] [--weights 1 10 100 1000 10000]
"""

from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

import dejax
from dejax import planning, workspace
from dejax.planning import input_space


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="data/monotone_crossing")
    ap.add_argument("--weights", type=float, nargs="+", default=[1.0, 10.0, 100.0, 1000.0, 10000.0])
    ap.add_argument("--iters", type=int, default=300, help="Adam steps per continuation stage")
    ap.add_argument("--lm-iters", type=int, default=40,
                    help="Levenberg-Marquardt trial steps after them, per continuation stage")
    ap.add_argument("--backwards-tol", type=float, default=0.01,
                    help="a continuation stage succeeds when alpha moves backwards by at most this [deg]")
    ap.add_argument("--save-theta", help="write the first stage's coefficients (JSON) here")
    args = ap.parse_args()
    p = dejax.Params()
    task = input_space.make_task(p, workspace.rest_pose(p, 1), workspace.rest_pose(p, -1), 2.0)
    cfg = input_space.InputSpaceConfig()
    stages, theta = [], None
    for w in [0.0] + list(args.weights):
        c = cfg if w == 0.0 else cfg._replace(w_monotone=w, learning_rate=0.03, adam_iter=args.iters,
                                              max_iter=args.iters + args.lm_iters,
                                              backwards_tol_deg=args.backwards_tol)
        res = input_space.optimise(p, task, c, theta0=theta, quiet=False)
        theta = res.theta
        if w == 0.0 and args.save_theta:
            pathlib.Path(args.save_theta).write_text(json.dumps(np.asarray(theta).tolist()) + "\n")
        pl = input_space.plan(p, task, theta, c)
        cl, emax, _, _ = planning.track(p, pl, dejax.simulate.DEFAULT_DT)
        end = np.asarray(input_space.end_error(task, pl.q[-1], pl.qd[-1]))
        arrived = input_space.arrived(end, c)
        stages.append(dict(w=w, success=res.success, arrived=arrived, it=res.iterations, wall=res.wall_time_s,
                           back=float(input_space.backwards_deg(pl.q[:, 2], 1.0)), umin=float(pl.u.min()), umax=float(pl.u.max()),
                           track=emax, end=end, pl=pl))
        print(f"w_monotone={w:g}: arrived at q_end at rest={arrived}, stage success={res.success} after {res.iterations} it ({res.wall_time_s:.0f} s), "
              f"alpha backwards {stages[-1]['back']:.3f} deg, u {stages[-1]['umin']:.4f}..{stages[-1]['umax']:.4f} N,"
              f" closed-loop max |dq| {emax:.2e}", flush=True)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    lines = ["w_monotone  arrived  success  iterations  wall_s  alpha_backwards_deg  u_min_N  u_max_N  cl_max_err  "
             "end_err(qx,qy,alpha,qxd,qyd,alphad)"]
    for s in stages:
        lines.append(f"{s['w']:10g}  {str(s['arrived']):7s}  {str(s['success']):7s}  {s['it']:10d}  {s['wall']:6.0f}  {s['back']:19.3f}  "
                     f"{s['umin']:7.4f}  {s['umax']:7.4f}  {s['track']:10.2e}  "
                     + " ".join(f"{x:.1e}" for x in s["end"]))
    out.with_suffix(".txt").write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for s in stages:
        t = np.asarray(s["pl"].t)
        ax[0].plot(t, np.degrees(np.asarray(s["pl"].q[:, 2])), label=f"w_monotone={s['w']:g} "
                   f"(back {s['back']:.2f} deg, arrived {s['arrived']})")
        u = np.asarray(s["pl"].u) / p.u_max
        line, = ax[1].plot(t, u[:, 0])
        ax[1].plot(t, u[:, 1], color=line.get_color(), ls="--")
    ax[0].set_ylabel("alpha [deg]")
    ax[0].legend(fontsize=7)
    ax[1].set_ylabel("u / u_max (DEA 1 solid, DEA 2 dashed)")
    ax[1].set_xlabel("t [s]")
    fig.suptitle("Fig. 4 crossing planned in input space")
    fig.savefig(out.with_suffix(".png"), dpi=100)
    print("\n".join(lines))
    print(f"wrote {out.with_suffix('.txt')} and {out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
