"""Benchmark: dejax's crossing planner against the trajectory-optimisation peer, CasADi + IPOPT.

The peer (``_peer_ocp``) is direct multiple shooting of the same model (``_peer_model``, the
equations of ``docs/model.md`` in CasADi symbolics; ``tests/test_peer_model.py`` checks it against
``dejax.model``), with the bound of dejax's input-space planner, ``0 ≤ u ≤ ρ û``
(``InputSpaceConfig.u_frac``), and the same start (and end) state as dejax's input-space task
(``input_space.task_of``: the workspace equilibria nearest to the requested angles; a sine's start on
the band). dejax runs ``dejax.plan(params, workspace, task)`` (the API, ``parametrization="auto"``).

The same fine-step check on both sides: the plan's trajectory simulated at ``simulate.DEFAULT_DT``
(the peer's piecewise-constant inputs re-simulated by ``simulate.open_loop`` from the start state;
dejax's plan is its own rollout at that step), u ∈ U = [0, û] at every sample, and the task's goal
(``planning.goal``: a move ends within 0.25° of the requested angle at rest, a sine stays within
min(0.25°, 5 % of A) of the requested sine at every sample). Wall times: the peer's from building
its NLP (CasADi's graph and IPOPT's set-up) to IPOPT's return; dejax's around ``dejax.plan`` (its
own re-planning at the fine step and PFL tracking included; compiling included unless the
persistent XLA cache holds the programs). Ratio: peer / dejax.

    python scripts/bench_peer.py [--workspace W.h5] [--tasks fig4 cross1 cross3 sine] [--quick]
                                 [--tune] [--out data/bench_peer]

``--quick``: the Fig. 4 task only, the peer on 2× longer intervals (a smoke run).
``--tune``: the peer alone on the first task, in each setting of ``TUNING`` (what the peer's
settings were chosen from), written to ``OUT_tune.txt``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import _peer_model
import _peer_ocp
import jax
import jax.numpy as jnp
import numpy as np
from _bench import write_outputs
from _peer_ocp import PeerConfig

import dejax
from dejax import planning, simulate, workspace
from dejax.planning import input_space

TASKS = {
    "fig4": ("Fig. 4 cross quintic", dejax.Quintic(-24.27, 24.27, 2.0)),
    "cross1": ("1 s cross quintic (bench_refine suite)", dejax.Quintic(-24.66, 14.18, 1.0)),
    "cross3": ("3 s cross quintic (bench_refine suite)", dejax.Quintic(-14.16, 11.58, 3.0)),
    "sine": ("Fig. 5 cross sine", dejax.Sine(24.0, 0.5, 2.0)),
}
"""The benchmark's tasks: key → (label, request). The 1 s and 3 s crossings are the suite's of
``bench_refine.py`` (``data/bench_refine.json``, angles as its task names give them)."""

PEER = PeerConfig()
"""The tuned peer (``--tune`` and ``docs/benchmarks.md`` say how it was chosen)."""

TUNING = (
    ("multiple shooting 100 x 20 RK4, exact Hessian, SI units (PEER)", PEER),
    ("  L-BFGS (hessian_approximation=limited-memory)", PEER._replace(hessian="limited-memory")),
    ("  10 RK4 steps per interval", PEER._replace(rk4_steps=10)),
    ("  scaled (mm, 10 um for qy, N / u_max)", PEER._replace(scaled=True)),
    ("  guess: rollout of the start's static input", PEER._replace(guess="rollout")),
    ("  guess: dejax's physical pull, simulated", PEER._replace(guess="pull")),
    ("  2 threads (Function.map)", PEER._replace(threads=2)),
    ("Radau collocation, degree 3, 0.02 s, exact Hessian, SI units", PEER._replace(method="collocation", expand=True)),
    ("  guess: dejax's physical pull", PEER._replace(method="collocation", expand=True, guess="pull")),
    ("  scaled", PEER._replace(method="collocation", expand=True, scaled=True)),
)
"""``--tune``: (label, settings) of the peer variants tried."""

DT = simulate.DEFAULT_DT


def peer_task(p, ws, task) -> tuple[_peer_ocp.PeerTask, tuple]:
    """The peer's task for a request, from dejax's input-space task (the same ends), and the
    request's ``planning.goal`` tuple."""
    args = task.arguments()
    t = input_space.task_of(p, ws.q, ws.u, ws.stable, *args)
    sine = int(t.kind) == input_space.TRACK_SINE
    x0 = np.concatenate([np.asarray(t.q_start), np.asarray(t.qd_start)])
    return _peer_ocp.PeerTask(sine, x0, np.asarray(t.q_end), np.asarray(t.u_start), np.asarray(t.u_end),
                              float(t.duration), float(t.amp), float(t.freq), float(t.center)), args


_open_loop = jax.jit(simulate.open_loop, static_argnums=(4,))


def check(p, args, t, q, qd, u) -> dict:
    """The fine-step check of a plan sampled at ``DT``: u ∈ U at every sample and the goal."""
    u = np.asarray(u)
    tol = input_space._parametrization.FEASIBILITY_TOL * p.u_max
    u_ok = bool(np.all(u >= -tol) and np.all(u <= p.u_max + tol))
    g = planning.goal(args, np.asarray(t), np.asarray(q), np.asarray(qd))
    return {"ok": u_ok and bool(g.met), "u_in_U": u_ok, "goal_met": bool(g.met), "deviation_deg": g.deviation_deg,
            "end_speed": np.abs(np.asarray(qd)[-1]).tolist(), "goal": g.note,
            "u_min": float(u.min()), "u_max": float(u.max())}


def peer_check(p, pt, args, res: _peer_ocp.PeerResult) -> dict:
    """Re-simulate the peer's inputs at ``DT`` through ``simulate.open_loop`` and check them."""
    per = int(round(res.h / DT))
    if abs(per * DT - res.h) > 1e-12:
        raise ValueError(f"peer interval {res.h} s is not a multiple of the check step {DT} s")
    uf = jnp.asarray(np.repeat(res.u, per, axis=0))
    r = _open_loop(p, jnp.asarray(pt.x_start[:3]), jnp.asarray(pt.x_start[3:]), uf, DT)
    return check(p, args, r.t, r.q, r.qd, r.u)


def run_peer(p, model, pt, args, cfg: PeerConfig) -> dict:
    """Solve with the peer and check the plan; a row of the results."""
    res = _peer_ocp.solve(p, pt, cfg, model)
    c = peer_check(p, pt, args, res)
    return {"converged": res.converged, "status": res.status, "iterations": res.iterations,
            "intervals": len(res.u), "rk4_steps": cfg.rk4_steps, "build_s": res.build_s, "solve_s": res.solve_s,
            "wall_s": res.build_s + res.solve_s, "check": c, "ok": res.converged and c["ok"]}


def run_dejax(p, ws, task, args) -> dict:
    """``dejax.plan`` on the task, timed, with the same check on its plan."""
    t0 = time.perf_counter()
    r = dejax.plan(p, ws, task)
    wall = time.perf_counter() - t0
    c = check(p, args, r.plan.t, r.plan.q, r.plan.qd, r.plan.u)
    return {"success": bool(r.success), "planner": r.planner, "iterations": int(r.iterations), "wall_s": wall,
            "planner_wall_s": float(r.wall_time_s), "tracking_max": float(r.tracking_max), "check": c,
            "ok": c["ok"]}


def fmt_side(s: dict) -> str:
    return f"{'yes' if s['ok'] else 'NO':>3s} {s['wall_s']:8.1f}"


def table(rows: list[dict], peer_cfg: PeerConfig) -> str:
    lines = [f"dejax bench_peer: dejax.plan (auto) against CasADi {_casadi_version()} + IPOPT direct multiple "
             f"shooting ({peer_cfg.interval_s:g} s intervals x {peer_cfg.rk4_steps} RK4 steps, Hessian "
             f"{peer_cfg.hessian}, {peer_cfg.linear_solver}, expand={peer_cfg.expand}, scaled={peer_cfg.scaled}, "
             f"guess {peer_cfg.guess}, u in [0, {peer_cfg.u_frac} u_max]); ok = the fine-step check (dt = {DT:g} s: "
             f"u in U at every sample, planning.goal)",
             f"{'task':42s} {'peer':>3s} {'wall s':>8s} {'iter':>5s} {'N':>4s}   {'dejax':>5s} {'wall s':>8s} "
             f"{'planner':>7s} {'success':>7s}   {'peer/dejax':>10s}"]
    for r in rows:
        pe, dj = r["peer"], r["dejax"]
        ratio = f"{r['ratio']:10.2f}" if r["ratio"] is not None else f"{'-':>10s}"
        lines.append(f"{r['label']:42s} {fmt_side(pe)} {pe['iterations']:5d} {pe['intervals']:4d}   "
                     f"{'yes' if dj['ok'] else 'NO':>5s} {dj['wall_s']:8.1f} {dj['planner']:>7s} "
                     f"{dj['success']!s:>7s}   {ratio}")
    lines.append("ratio: peer wall / dejax wall, where both pass the check")
    for r in rows:
        lines.append(f"  {r['key']}: peer: {r['peer']['status']}, build {r['peer']['build_s']:.1f} s + solve "
                     f"{r['peer']['solve_s']:.1f} s; {r['peer']['check']['goal']}")
        lines.append(f"  {r['key']}: dejax: {r['dejax']['iterations']} iterations, planner "
                     f"{r['dejax']['planner_wall_s']:.1f} s; {r['dejax']['check']['goal']}")
    return "\n".join(lines)


def _casadi_version() -> str:
    import casadi

    return casadi.__version__


def tune(p, ws, key, out) -> None:
    """The peer alone on one task in every setting of ``TUNING``; ``OUT_tune.txt``."""
    model = _peer_model.build(p)
    label, task = TASKS[key]
    pt, args = peer_task(p, ws, task)
    lines = [f"dejax bench_peer --tune: the peer on {label} ({task}) in each setting; ok = the fine-step check",
             f"{'setting':62s} {'ok':>3s} {'status':>22s} {'iter':>5s} {'build s':>8s} {'solve s':>8s} "
             f"{'end |qd|':>9s} {'dev deg':>8s}"]
    print(lines[0], flush=True)
    for name, cfg in TUNING:
        r = run_peer(p, model, pt, args, cfg)
        c = r["check"]
        lines.append(f"{name:62s} {'yes' if r['ok'] else 'NO':>3s} {r['status'][:22]:>22s} {r['iterations']:5d} "
                     f"{r['build_s']:8.1f} {r['solve_s']:8.1f} {max(c['end_speed']):9.1e} "
                     f"{c['deviation_deg']:8.3f}")
        print(lines[-1], flush=True)
    text = "\n".join(lines)
    pathlib.Path(str(out) + "_tune.txt").write_text(text + "\n")
    print(f"wrote {out}_tune.txt")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", help="workspace file (default: build the 200 x 200 x 400 one in memory)")
    ap.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS), help="tasks to run")
    ap.add_argument("--quick", action="store_true", help="smoke run: Fig. 4 only, peer on 2x longer intervals")
    ap.add_argument("--tune", action="store_true", help="the peer alone on the first task in each TUNING setting")
    ap.add_argument("--out", default="data/bench_peer", help="output stem (OUT.json, OUT.txt)")
    args = ap.parse_args()
    p = dejax.Params()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if args.workspace:
        ws = dejax.load_workspace(args.workspace, params=p)
    else:
        dejax.enable_cache()
        ws = dejax.compute_workspace(p, workspace.Grid())
    if args.tune:
        tune(p, ws, args.tasks[0], out)
        return
    keys = ["fig4"] if args.quick else args.tasks
    # --quick: half the intervals, the same RK4 step (a longer one is unstable on the axial mode)
    cfg = PEER._replace(interval_s=2 * PEER.interval_s, rk4_steps=2 * PEER.rk4_steps) if args.quick else PEER
    model = _peer_model.build(p)
    rows = []
    for key in keys:
        label, task = TASKS[key]
        pt, gargs = peer_task(p, ws, task)
        print(f"{label}: dejax ...", flush=True)
        dj = run_dejax(p, ws, task, gargs)
        print(f"  dejax ok={dj['ok']} {dj['wall_s']:.1f} s ({dj['planner']}, success {dj['success']}); "
              f"{dj['check']['goal']}", flush=True)
        print(f"{label}: peer ...", flush=True)
        pe = run_peer(p, model, pt, gargs, cfg)
        print(f"  peer ok={pe['ok']} {pe['wall_s']:.1f} s ({pe['iterations']} iterations, {pe['status']}); "
              f"{pe['check']['goal']}", flush=True)
        ratio = pe["wall_s"] / dj["wall_s"] if pe["ok"] and dj["ok"] else None
        rows.append({"key": key, "label": label, "task": task.to_dict(), "peer": pe, "dejax": dj, "ratio": ratio,
                     "peer_config": cfg._asdict()})
        pathlib.Path(str(out) + ".json").write_text(json.dumps(rows, indent=1))  # what is done so far
    write_outputs(str(out), [table(rows, cfg)], rows)


if __name__ == "__main__":
    main()
