"""Benchmark: gradient refinement against the paper's random retry, and batched against sequential.

A seeded suite of tasks over the whole workspace: quintic moves between
random stable equilibria within each side and across the unstable middle,
durations 0.5–3 s, and sinusoids of several amplitudes, centres and
frequencies. Three methods: the paper's own planner with its random retry
(``parametrization="paper"``: qy = P10(α) + hump), the same retry in the band
parametrization, and the gradient method, ``planning.auto_task`` (``dejax plan``'s default): band refinement, and
the input-space planner (``dejax.crossing``) for a task across the straight
pose or one the band refinement does not solve. Success: planned u in U at
every sample (dt = 1e-4 s), closed-loop max task-space error < 1e-4 (m, rad)
and, for an input-space plan, its goal (at q_end at rest; α within
min(0.25°, 5 % of the amplitude) of a sine). Band times are warm (each step
count is compiled once before timing); input-space times include compiling.

    python scripts/bench_refine.py [--workspace WS.h5] [--out data/bench_refine] [--phase all|suite|batch|shared|recheck]

``--phase shared`` re-times only the tasks that the stored suite (``OUT.json``)
found both a retry and the gradient method solve (22 tasks: about 30 min on the 2-core CPU,
mostly compiling), the time-to-feasible comparison without the whole suite (about 2 h).
``--phase recheck`` runs the gradient method alone on the stored suite and reports every task
whose outcome changed: the success target on the current code, without the retries.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import dejax
from _bench import interleaved_medians
from dejax import io, planning, workspace
from dejax.planning import refinement
from dejax._optimise import lanes as _lanes

TRACK_TOL = 1e-4
CAP_S = 60.0  # time-to-success: a method that does not succeed counts as this [s]
CLASS_TARGET = 0.95  # success per class
RETRY_MAX_ITER = 50  # the CLI default of --method random
DURATIONS = (0.5, 1.0, 2.0, 3.0)


def suite(ws, rng):
    q, st = ws["q"], ws["stable"]
    deg = np.degrees(q[:, 2])
    left = deg[st & (deg < -5)]
    right = deg[st & (deg > 5)]
    tasks = []
    for side in (left, right):
        for _ in range(6):
            a, b = rng.choice(side, 2, replace=False)
            tasks.append(("side quintic", "quintic", float(a), float(b), float(rng.choice(DURATIONS)), 0.0))
    for T in (1.0, 2.0, 3.0):
        tasks.append(("cross quintic", "quintic", float(rng.choice(left)), float(rng.choice(right)), T, 0.0))
    for side, sign in ((left, -1), (right, 1)):
        for _ in range(7):
            amp = float(rng.choice([2.0, 4.0, 6.0, 8.0]))
            center = sign * float(rng.uniform(10.0, 18.0))
            tasks.append(("side sine", "sine", amp, float(rng.choice([0.5, 1.0, 2.0])),
                          float(rng.choice(DURATIONS)), center))
    for amp, f, T in ((20.0, 0.5, 1.0), (24.0, 1.0, 1.0), (22.0, 0.25, 3.0)):
        tasks.append(("cross sine", "sine", amp, f, T, 0.0))
    return tasks + harder(left, right, np.random.default_rng(20261218))


def harder(left, right, rng):
    """Ten more one-side tasks of the kinds whose hump-free plan tends to leave U (drawn from their
    own seed, so the first 32 tasks stay those of ``suite``'s seed): wide 0.5 s moves from the
    side's end stops, and 2 Hz sines."""
    tasks = []
    for side in (left, right):
        lo, hi = np.sort(np.abs(side))[[0, -1]]
        outer = float(side[np.argmax(np.abs(side))])  # the pose farthest from the middle
        inner = side[np.abs(side) - lo < 0.35 * (hi - lo)]  # the inner third of the side
        tasks.append(("side quintic", "quintic", outer, float(rng.choice(inner)), 0.5, 0.0))
        tasks.append(("side quintic", "quintic", float(rng.choice(inner)), outer, 0.5, 0.0))
    for side, sign in ((left, -1), (right, 1)):
        for _ in range(3):
            tasks.append(("side sine", "sine", float(rng.choice([4.0, 6.0, 8.0])), 2.0,
                          float(rng.choice(DURATIONS[:3])), sign * float(rng.uniform(11.0, 17.0))))
    return tasks


def task_name(t):
    """A suite task's row name in the table and ``OUT.json``."""
    return f"{t[1]} {t[2]:.2f} {t[3]:.2f} T={t[4]} c={t[5]:.1f}"


def spec_of(p, ws, t):
    _, prof, a, b, T, c = t
    return planning.band_task(p, ws["q"], ws["u"], ws["stable"], prof, np.radians(a),
                              np.radians(b) if prof == "quintic" else b, T, np.radians(c))


def task_args(t):
    """A suite row ``(cls, profile, a, b, T, c)`` (degrees, Hz, s) as the planners' task tuple (rad, Hz, s)."""
    _, prof, a, b, T, c = t
    return (prof, np.radians(a), np.radians(b) if prof == "quintic" else b, T, np.radians(c))


def goal_met(t, pl):
    """The task's own goal on a plan (``dejax.planning.task_goal``: the requested sine, or arrival at rest)."""
    return planning.goal(task_args(t), pl.t, pl.q, pl.qd).met


def run_random(p, spec, T, t=None):
    steps = int(round(T / dejax.simulate.DEFAULT_DT))
    res = planning.random_retry(p, lambda h: planning.band_attempt(p, spec, h, steps), max_iter=RETRY_MAX_ITER)
    cl, emax, _, u_ok = planning.track(p, res.plan, dejax.simulate.DEFAULT_DT)
    ok = bool(res.report.feasible) and emax < TRACK_TOL and (t is None or goal_met(t, res.plan))
    return ok, res.iterations, res.wall_time_s, res.report


def run_paper(p, ws, t):
    """The paper's own planner with its retry: α planned, ``qy = P10(α) + hump`` (``parametrization="paper"``).
    Its attempt is a new jitted closure per task, compiled (one hump-free attempt) before the retry is timed."""
    _, prof, a, b, T, c = t
    try:
        attempt, _ = planning.task_planner(p, ws["q"], ws["u"], ws["stable"], prof, np.radians(a),
                                           np.radians(b) if prof == "quintic" else b, T, np.radians(c),
                                           dejax.simulate.DEFAULT_DT, "paper")
    except planning.PlanningError as exc:  # e.g. no path through the equilibrium set
        return False, 0, float("nan"), str(exc)
    jax.block_until_ready(attempt(planning.NO_HUMP))
    res = planning.random_retry(p, attempt, max_iter=RETRY_MAX_ITER)
    ok = (bool(res.report.feasible) and planning.track(p, res.plan, dejax.simulate.DEFAULT_DT)[1] < TRACK_TOL
          and goal_met(t, res.plan))
    return ok, res.iterations, res.wall_time_s, res.report


@contextlib.contextmanager
def warm_group(p, spec, duration, c):
    """Compile a group of tasks of one duration and basis (``spec`` is one of them, ``c`` its
    refinement settings) before timing it, and drop the compiled code afterwards.

    Compiled: the retry's attempt and all three refinement phases (forward check, Adam step, LM
    Jacobian, from a correction far from feasible), so every timed run is warm. Dropped after
    each group, so that the compiled code of a whole suite never has to fit in the process's
    memory maps at once.
    """
    with fresh_caches():
        run_random(p, spec, duration)
        refinement.refine_batch(p, refinement.stack([spec]), c._replace(adam_iter=1, max_iter=2),
                            theta0=np.full((1, c.basis), 25.0))
        yield


@contextlib.contextmanager
def fresh_caches():
    """Drop the compiled code of a group of tasks when it is done (``warm_group`` says why)."""
    try:
        yield
    finally:
        refinement.PROGRAMS.clear()
        jax.clear_caches()


def gradient_config(t, cfg):
    """The task's refinement settings: ``cfg`` with the correction basis ``refinement.basis_for`` picks."""
    _, prof, _, b, T, _ = t
    return cfg._replace(basis=refinement.basis_for(prof, T, b if prof == "sine" else 0.0))


def run_gradient(p, ws, t, cfg):
    """``planning.auto_task`` (``dejax plan``'s default): band refinement, or the input-space planner for a
    task across the straight pose or one the band refinement does not solve."""
    _, prof, a, b, T, c = t
    task = task_args(t)
    r = planning.auto_task(p, ws["q"], ws["u"], ws["stable"], *task, cfg)
    ok, note = planning.verdict(r, task, TRACK_TOL)
    return ok, int(r.iterations), r.wall_time_s, r.report, r, note


def figure(rows, classes, path):
    """Success per class for the three methods, and wall time per task (random against gradient)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = np.arange(len(classes))
    for k, (m, c, lab) in enumerate((("paper", "tab:red", "paper (P10 + retry)"),
                                     ("random", "tab:orange", "random (band + retry)"),
                                     ("gradient", "tab:blue", "gradient (auto)"))):
        ok = [sum(r[f"{m}_ok"] for r in rows if r["class"] == cl) for cl in classes]
        a1.bar(x + (k - 1) * 0.28, ok, 0.28, color=c, label=lab)
    a1.bar(x, [sum(r["class"] == cl for r in rows) for cl in classes], 0.9, fill=False, edgecolor="k",
           label="tasks")
    a1.set_xticks(x, classes, rotation=15)
    a1.set_ylabel("tasks solved")
    a1.legend(fontsize=8)
    for cl, mk in zip(classes, "osD^v"):
        rs = [r for r in rows if r["class"] == cl]
        a2.scatter([r["random_s"] for r in rs], [r["gradient_s"] for r in rs], marker=mk, label=cl)
    lim = [min(min(r["random_s"], r["gradient_s"]) for r in rows) * 0.8,
           max(max(r["random_s"], r["gradient_s"]) for r in rows) * 1.25]
    a2.plot(lim, lim, "k:", lw=1)
    a2.set_xscale("log")
    a2.set_yscale("log")
    a2.set_xlabel("random retry wall time [s]")
    a2.set_ylabel("gradient (auto_task) wall time [s]")
    a2.legend(fontsize=8)
    fig.suptitle("bench_refine: the random hump retry (paper's and band parametrizations) against gradient "
                 "planning\n(planning.auto_task: band refinement, input space across the middle or where it fails)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


@contextlib.contextmanager
def one_worker():
    """Run ``_lanes``' calls one at a time (as ``DEJAX_WORKERS=1`` would)."""
    saved = _lanes.workers
    _lanes.workers = lambda: 1
    try:
        yield
    finally:
        _lanes.workers = saved


def batch_phase(p, ws, n, cfg, out):
    """Batched against sequential on n side quintics of 0.5 s between random stable equilibria.

    Four measurements: the forward-only check, one Adam step (value and
    ``jax.grad``) and one Levenberg–Marquardt Jacobian (``jax.jacfwd``), the
    units of work ``refine_batch`` is made of, on n lanes against n one-lane
    calls; and whole ``refine_batch`` runs (each task stops at its own first
    success, so one slow task sets the batched time). Batched as the library
    runs it: ``refinement.STEP_LANES`` tasks per check or Adam call and
    ``refinement.LM_LANES`` per Jacobian, ``_lanes.workers()`` calls at a time; and
    again on one worker, which separates the lanes' gain from the threads'.
    """
    rng = np.random.default_rng(20261216)
    q, st = ws["q"], ws["stable"]
    deg = np.degrees(q[:, 2])
    pool = [deg[st & (deg < -5)], deg[st & (deg > 5)]]
    singles = []
    for i in range(n):
        a, b = rng.choice(pool[i % 2], 2, replace=False)
        singles.append(spec_of(p, ws, ("batch", "quintic", float(a), float(b), 0.5, 0.0)))
    bspecs = refinement.stack(singles)
    ones = [refinement.stack([s]) for s in singles]
    steps = refinement._steps(0.5, cfg.dt)
    check = refinement.compiled_check(p, cfg, steps)
    opt, step = refinement.compiled_step(p, cfg, steps)
    jac = refinement.compiled_jacobian(p, cfg, steps)
    th = jnp.full((n, cfg.basis), 1.0)  # a non-zero correction: a real gradient step and Jacobian
    stt = jax.vmap(opt.init)(th)
    live = jnp.zeros(n, bool)

    st1 = jax.tree_util.tree_map(lambda x: x[:1], stt)

    # One call after the other, each result waited for (as a loop over tasks would use it).
    def seq_check():
        return [jax.block_until_ready(check(th[:1], o)[0]) for o in ones]

    def seq_step():
        return [jax.block_until_ready(step(th[:1], st1, o, live[:1])[0]) for o in ones]

    def seq_jac():
        return [jax.block_until_ready(jac(th[:1], o)[0]) for o in ones]

    res = {}
    lanes = refinement.STEP_LANES
    ks = np.arange(n)

    # Batched as refine_batch runs it: STEP_LANES tasks per call (the rest padded to a bucket),
    # the calls _lanes.workers() at a time; and on one worker, to tell the lanes from the threads.
    def batched_check():
        return _lanes.over(check, bspecs, n, lanes)(ks, th)[0]

    def batched_step():
        def call(idx, t, s):
            return step(jnp.asarray(t), s, _lanes.take(bspecs, idx), live[idx])[0]
        return _lanes.map_chunks(call, ks, n, lanes, th, stt)

    def batched_jac():  # as refine_batch's LM phase runs it: LM_LANES tasks per call
        return _lanes.over(jac, bspecs, n, refinement.LM_LANES)(ks, th)[0]

    workers = _lanes.workers()
    for name, fb, fs in (("check", batched_check, seq_check), ("step", batched_step, seq_step),
                         ("jac", batched_jac, seq_jac)):
        print(f"timing {name} ...", flush=True)
        fb()  # compile
        fs()
        med, _ = interleaved_medians((("batch", contextlib.nullcontext, fb), ("seq", contextlib.nullcontext, fs),
                                      ("one", one_worker, fb)), 3)
        res[name], res[name + "1"] = (med["batch"], med["seq"]), med["one"]
    # Whole refinements (compile first: the batch's buckets and the one-lane ones).
    refinement.refine_batch(p, bspecs, cfg)
    refinement.refine_batch(p, ones[0], cfg._replace(adam_iter=1, max_iter=2), theta0=np.full((1, cfg.basis), 25.0))
    with one_worker():
        refinement.refine_batch(p, bspecs, cfg)
    med, last = interleaved_medians(
        (("batch", contextlib.nullcontext, lambda: refinement.refine_batch(p, bspecs, cfg)),
         ("seq", contextlib.nullcontext, lambda: [refinement.refine_batch(p, o, cfg) for o in ones]),
         ("one", one_worker, lambda: refinement.refine_batch(p, bspecs, cfg))), 3)
    rb, rs = last["batch"], last["seq"]
    t_batch, t_seq, t_one = med["batch"], med["seq"], med["one"]
    same = max(float(np.abs(a.theta[0] - rb.theta[k]).max()) for k, a in enumerate(rs))
    lines = [f"dejax bench_refine, batched against sequential: {n} side quintics of 0.5 s (refinement step "
             f"{cfg.dt:g} s, {steps} steps); medians of 3 interleaved rounds (batched, sequential, 1 worker "
             f"in turn); batched calls of {lanes} tasks ({refinement.LM_LANES} for the Jacobian), "
             f"{workers} at a time (_lanes.workers)",
             f"{'work':34s} {'batched s':>10s} {'sequential s':>13s} {'speed-up':>9s}   "
             f"{'batched, 1 worker':>17s}"]
    for name, label in (("check", "forward-only loss (iteration 0)"),
                        ("step", "one Adam step (jax.grad)"),
                        ("jac", "one LM Jacobian (jax.jacfwd)")):
        b_, s_ = res[name]
        b1 = res[name + "1"]
        lines.append(f"{label:34s} {b_:10.3f} {s_:13.3f} {s_ / b_:8.1f}x   {b1:10.3f} s ({s_ / b1:.1f}x)")
    lines.append(f"{'whole refine_batch (max_iter ' + str(cfg.max_iter) + ')':34s} {t_batch:10.3f} {t_seq:13.3f} "
                 f"{t_seq / t_batch:8.1f}x   {t_one:10.3f} s ({t_seq / t_one:.1f}x)")
    lines.append(f"  whole refine_batch: {int(rb.success_refine.sum())}/{n} feasible, iterations median "
                 f"{np.median(rb.iterations):.0f}, max {rb.iterations.max()}")
    lines.append(f"max |theta_batch - theta_single| = {same:.1e}")
    text = "\n".join(lines)
    print(text)
    pathlib.Path(str(out) + "_batch.txt").write_text(text + "\n")


def shared_phase(p, ws, cfg, out, rounds=3):
    """Re-time the tasks that a retry and the gradient method both solved in the stored suite.

    The suite is rebuilt from its seed and matched to ``OUT.json`` row by row (an error if the
    workspace gives other tasks). Each task's methods run in turn, ``rounds`` times (warm: each
    group of a step count and basis is compiled first, as in the suite); a task's time is its
    median, and a method that no longer solves a task it solved is reported.
    """
    path, rows, tasks, names = stored_suite(ws, out)
    pick = [i for i, r in enumerate(rows) if r["gradient_ok"] and (r["random_ok"] or r["paper_ok"])]
    specs = {i: spec_of(p, ws, tasks[i]) for i in pick}
    keys = {i: (tasks[i][4], gradient_config(tasks[i], cfg).basis) for i in pick}
    times = {i: {"random": [], "paper": [], "gradient": []} for i in pick}
    changed = []
    for key in sorted(set(keys.values())):
        group = [i for i in pick if keys[i] == key]
        c = gradient_config(tasks[group[0]], cfg)
        with warm_group(p, specs[group[0]], key[0], c):
            for i in group:
                for _ in range(rounds):
                    for m, fn in (("random", lambda: run_random(p, specs[i], tasks[i][4], tasks[i])),
                                  ("paper", lambda: run_paper(p, ws, tasks[i])),
                                  ("gradient", lambda: run_gradient(p, ws, tasks[i], c))):
                        if not rows[i][f"{m}_ok"]:
                            continue
                        res = fn()
                        times[i][m].append(res[2])
                        if not res[0]:
                            changed.append(f"{names[i]}: {m} no longer succeeds")
                print(f"{rows[i]['class']:14s} {names[i]:38s} " + "  ".join(
                    f"{m} {np.median(v):.3f} s" for m, v in times[i].items() if v), flush=True)
    lines = [f"dejax bench_refine --phase shared: the tasks a retry and the gradient method both solved in "
             f"{path.name}, re-timed (median of {rounds} runs each, the methods in turn)"]
    for m in ("random", "paper"):
        both = [i for i in pick if rows[i][f"{m}_ok"]]
        if both:
            tm_ = np.median([np.median(times[i][m]) for i in both])
            tg = np.median([np.median(times[i]["gradient"]) for i in both])
            lines.append(f"tasks {m} and gradient both solve: {len(both)}; median time-to-feasible {m} {tm_:.3f} s, "
                         f"gradient {tg:.3f} s, ratio {tm_ / tg:.2f} (stored suite: {m} "
                         f"{np.median([rows[i][f'{m}_s'] for i in both]):.3f} s, gradient "
                         f"{np.median([rows[i]['gradient_s'] for i in both]):.3f} s)")
    lines += list(dict.fromkeys(changed)) or ["every method still solves every task it solved in the suite"]
    text = "\n".join(lines)
    print(text)
    pathlib.Path(str(out) + "_shared.txt").write_text(text + "\n")
    print(f"wrote {out}_shared.txt")


def stored_suite(ws, out):
    """``(path, rows, tasks, names)``: the stored rows of ``OUT.json`` and the seeded suite's tasks and
    their names, matched row by row (an error if the workspace gives other tasks)."""
    path = pathlib.Path(str(out) + ".json")
    rows = json.loads(path.read_text())
    tasks = suite(ws, np.random.default_rng(20261215))
    names = [task_name(t) for t in tasks]
    if names != [r["task"] for r in rows]:
        raise SystemExit(f"{path} holds another suite than this workspace gives: run --phase suite first")
    return path, rows, tasks, names


def recheck_phase(p, ws, cfg, out):
    """Run the gradient method alone on every task of the stored suite, and report each task whose
    success or parametrization differs from ``OUT.json``: the success target re-checked on the current
    code without the retries (about 30 min on the 2-core CPU instead of 2 h). Times include compiling."""
    path, rows, tasks, names = stored_suite(ws, out)
    keys = [(t[4], gradient_config(t, cfg).basis) for t in tasks]
    now = [None] * len(tasks)
    log = []
    for key in sorted(set(keys)):
        group = [i for i, k in enumerate(keys) if k == key]
        with fresh_caches():
            for i in group:
                ok, it, s, _, r, note = run_gradient(p, ws, tasks[i], gradient_config(tasks[i], cfg))
                now[i] = (ok, r.parametrization, it, note)
                log.append(f"{rows[i]['class']:14s} {names[i]:38s} gradient {ok!s:5s} {it:4d} {s:7.2f}s "
                           f"({r.parametrization}; stored: {rows[i]['gradient_ok']}, "
                           f"{rows[i]['gradient_parametrization']}, {rows[i]['gradient_iter']} steps)")
                print(log[-1], flush=True)
    solvable = [i for i, r in enumerate(rows) if r["gradient_ok"] or r["random_ok"] or r["paper_ok"]]
    lines = [f"dejax bench_refine --phase recheck: the gradient method (planning.auto_task) alone on the "
             f"{len(tasks)} tasks of {path.name}, against its stored rows",
             f"gradient success: {sum(n[0] for n in now)}/{len(tasks)} (stored: "
             f"{sum(r['gradient_ok'] for r in rows)}/{len(tasks)}); on the {len(solvable)} tasks some method "
             f"solved in the suite: {sum(now[i][0] for i in solvable)}/{len(solvable)}"]
    for c in sorted({r["class"] for r in rows}):
        idx = [i for i, r in enumerate(rows) if r["class"] == c]
        lines.append(f"  {c:14s} {sum(now[i][0] for i in idx)}/{len(idx)} (stored "
                     f"{sum(rows[i]['gradient_ok'] for i in idx)}; random {sum(rows[i]['random_ok'] for i in idx)}, "
                     f"paper {sum(rows[i]['paper_ok'] for i in idx)})")
    changed = [f"  {names[i]}: now {n[0]} in {n[1]} ({n[2]} steps{', ' + n[3] if n[3] else ''}), stored "
               f"{rows[i]['gradient_ok']} in {rows[i]['gradient_parametrization']} ({rows[i]['gradient_iter']} steps)"
               for i, n in enumerate(now) if (n[0], n[1]) != (rows[i]["gradient_ok"], rows[i]["gradient_parametrization"])]
    lines += (["tasks whose outcome changed:"] + changed) if changed else ["every task has its stored outcome"]
    text = "\n".join(lines)
    print(text)
    pathlib.Path(str(out) + "_recheck.txt").write_text("\n".join(lines[:1] + log + lines[1:]) + "\n")
    print(f"wrote {out}_recheck.txt")


def restated(rows, classes):
    """The targets as stated in terms of the task's own goal: the gradient method's success per class
    against ``CLASS_TARGET``; and, on the tasks whose hump-free plan fails (neither retry succeeds at
    its iteration 0) but some method succeeds, each method's median time-to-success (a method that
    does not succeed counts as ``CAP_S``) and the share it solves within ``CAP_S``, over all such
    tasks and over the one-side ones."""
    lines = [f"gradient success per class (target >= {CLASS_TARGET:.0%}): " + "; ".join(
        f"{c} {sum(r['gradient_ok'] for r in rows if r['class'] == c)}/{sum(r['class'] == c for r in rows)} "
        f"({sum(r['gradient_ok'] for r in rows if r['class'] == c) / sum(r['class'] == c for r in rows):.0%}"
        f"{'' if sum(r['gradient_ok'] for r in rows if r['class'] == c) >= CLASS_TARGET * sum(r['class'] == c for r in rows) else ', missed'})"
        for c in classes)]

    def hump_free(r):
        return (r["random_ok"] and r["random_iter"] == 0) or (r["paper_ok"] and r["paper_iter"] == 0)

    hard = [r for r in rows if not hump_free(r) and any(r[f"{m}_ok"] for m in ("random", "paper", "gradient"))]
    for label, sub in (("all", hard), ("one side", [r for r in hard if r["class"].startswith("side")])):
        if not sub:
            lines.append(f"tasks whose hump-free plan fails and some method solves ({label}): none")
            continue
        tts = {m: [r[f"{m}_s"] if r[f"{m}_ok"] else CAP_S for r in sub] for m in ("random", "paper", "gradient")}
        med = {m: float(np.median(v)) for m, v in tts.items()}
        within = {m: sum(r[f"{m}_ok"] and r[f"{m}_s"] <= CAP_S for r in sub) for m in tts}
        lines.append(f"tasks whose hump-free plan fails and some method solves ({label}): {len(sub)}; median "
                     f"time-to-success (no success = {CAP_S:g} s) random {med['random']:.2f} s, paper "
                     f"{med['paper']:.2f} s, gradient {med['gradient']:.2f} s; retry / gradient "
                     f"{med['random'] / med['gradient']:.1f}x (random), {med['paper'] / med['gradient']:.1f}x "
                     f"(paper; target >= 5x); solved within {CAP_S:g} s: random {within['random']}/{len(sub)}, "
                     f"paper {within['paper']}/{len(sub)}, gradient {within['gradient']}/{len(sub)}")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", help="workspace file (default: build the 200 x 200 x 400 one)")
    ap.add_argument("--out", default="data/bench_refine", help="output stem for the table and figure")
    ap.add_argument("--batch", type=int, default=100, help="tasks in the batched-vs-sequential run")
    ap.add_argument("--phase", choices=("all", "suite", "batch", "shared", "recheck"), default="all",
                    help="run the task suite, the batched-vs-sequential run, or both (default); shared: "
                         "re-time the tasks both methods solved in the stored suite (OUT.json); recheck: run "
                         "the gradient method alone on the stored suite and report what changed")
    args = ap.parse_args()
    p = dejax.Params()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    wpath = args.workspace or str(out.parent / "bench_workspace.h5")
    if not args.workspace:
        io.stream_workspace(wpath, p, workspace.Grid(200, 200, 400), quiet=True)
    ws = io.read_workspace(wpath)
    cfg = refinement.RefineConfig(max_iter=30)
    if args.phase in ("shared", "recheck"):
        (shared_phase if args.phase == "shared" else recheck_phase)(p, ws, cfg, out)
        return
    if args.phase in ("all", "batch"):
        batch_phase(p, ws, args.batch, cfg, out)
    if args.phase == "batch":
        return
    rng = np.random.default_rng(20261215)
    tasks = suite(ws, rng)
    specs = [spec_of(p, ws, t) for t in tasks]
    # Tasks run grouped by (duration, basis), each group warm (``warm_group``).
    keys = [(t[4], gradient_config(t, cfg).basis) for t in tasks]
    rows = [None] * len(tasks)
    for key in sorted(set(keys)):
        group = [i for i, k in enumerate(keys) if k == key]
        c = gradient_config(tasks[group[0]], cfg)
        with warm_group(p, specs[group[0]], key[0], c):
            for i in group:
                t, spec = tasks[i], specs[i]
                rr = run_random(p, spec, t[4], t)
                pp = run_paper(p, ws, t)
                gg = run_gradient(p, ws, t, c)  # every task of the group has the group's basis
                rows[i] = {"class": t[0], "task": task_name(t),
                           "basis": c.basis,
                           "random_ok": rr[0], "random_iter": rr[1], "random_s": rr[2],
                           "random_margin_N": float(rr[3].margin), "random_worst_t": float(rr[3].worst_time),
                           "paper_ok": pp[0], "paper_iter": pp[1], "paper_s": pp[2],
                           "paper_margin_N": float(pp[3].margin) if not isinstance(pp[3], str) else float("nan"),
                           "gradient_ok": gg[0], "gradient_iter": gg[1], "gradient_s": gg[2],
                           "gradient_margin_N": float(gg[3].margin), "gradient_worst_t": float(gg[3].worst_time),
                           "gradient_parametrization": gg[4].parametrization, "gradient_goal": gg[5],
                           "diverged": bool(rr[3].diverged) or bool(gg[3].diverged),
                           "gradient_loss": [float(x) for x in gg[4].history["loss"] if np.isfinite(x)]}
                r = rows[i]
                print(f"{r['class']:14s} {r['task']:38s} K={c.basis:2d} random {r['random_ok']!s:5s} "
                      f"{r['random_iter']:3d} {r['random_s']:7.2f}s | paper {r['paper_ok']!s:5s} {r['paper_iter']:3d} "
                      f"{r['paper_s']:7.2f}s | gradient {r['gradient_ok']!s:5s} "
                      f"{r['gradient_iter']:3d} {r['gradient_s']:7.2f}s ({r['gradient_parametrization']})", flush=True)

    # Table.
    classes = sorted({r["class"] for r in rows})
    methods = ("random", "paper", "gradient")
    unsolvable = [r for r in rows if not any(r[f"{m}_ok"] for m in methods)]
    solvable = [r for r in rows if any(r[f"{m}_ok"] for m in methods)]
    lines = [f"dejax bench_refine: {len(rows)} tasks; success = u in U, closed-loop max error < {TRACK_TOL:g} "
             f"(and an input-space plan's goal); random = the retry (max_iter={RETRY_MAX_ITER}) in the band "
             f"parametrization; paper = the retry in the paper's (qy = P10(alpha) + hump); gradient = "
             f"planning.auto_task: band refinement max_iter={cfg.max_iter} (Adam {cfg.adam_iter} steps, lr "
             f"{cfg.learning_rate}, then Levenberg-Marquardt), input space (input_space.default_config) across the "
             f"straight pose or where the band fails",
             f"{'class':14s} {'n':>3s} {'random ok':>9s} {'paper ok':>8s} {'gradient ok':>11s} {'(in input)':>10s} "
             f"{'med s rnd':>9s} {'med s pap':>9s} {'med s grad':>10s} {'med it rnd':>10s} {'med it pap':>10s} "
             f"{'med it grad':>11s}"]
    for c in classes + ["all"]:
        rs_ = [r for r in rows if c in ("all", r["class"])]
        med = {m: (np.nanmedian([r[f"{m}_s"] for r in rs_]), np.median([r[f"{m}_iter"] for r in rs_]))
               for m in methods}
        lines.append(f"{c:14s} {len(rs_):3d} {sum(r['random_ok'] for r in rs_):9d} "
                     f"{sum(r['paper_ok'] for r in rs_):8d} {sum(r['gradient_ok'] for r in rs_):11d} "
                     f"{sum(r['gradient_ok'] and r['gradient_parametrization'] == 'input' for r in rs_):10d} "
                     f"{med['random'][0]:9.3f} {med['paper'][0]:9.3f} {med['gradient'][0]:10.3f} "
                     f"{med['random'][1]:10.1f} {med['paper'][1]:10.1f} {med['gradient'][1]:11.1f}")
    for m in ("random", "paper"):
        both = [r for r in rows if r[f"{m}_ok"] and r["gradient_ok"]]
        if both:
            tm_, tg = np.median([r[f"{m}_s"] for r in both]), np.median([r["gradient_s"] for r in both])
            lines.append(f"tasks {m} and gradient both solve: {len(both)} (of them {m} at iteration 0: "
                         f"{sum(r[f'{m}_iter'] == 0 for r in both)}); median time-to-feasible {m} {tm_:.3f} s, "
                         f"gradient {tg:.3f} s, ratio {tm_ / tg:.2f}")
    lines += restated(rows, classes)
    lines.append(f"solvable by some method: {len(solvable)}; gradient success on them "
                 f"{sum(r['gradient_ok'] for r in solvable)}/{len(solvable)}")
    lines.append(f"no method feasible ({len(unsolvable)}, counted apart):")
    for r in unsolvable:
        lines.append(f"  {r['class']:14s} {r['task']:38s} best margin paper {r['paper_margin_N']:.3g} N, "
                     f"random {r['random_margin_N']:.3g} N at "
                     f"t={r['random_worst_t']:.3f} s, gradient {r['gradient_margin_N']:.3g} N at "
                     f"t={r['gradient_worst_t']:.3f} s ({r['gradient_parametrization']}"
                     f"{'; ' + r['gradient_goal'] if r['gradient_goal'] else ''}), zero dynamics diverged: "
                     f"{r['diverged']}")
    text = "\n".join(lines)
    print(text)
    pathlib.Path(str(out) + ".txt").write_text(text + "\n")
    pathlib.Path(str(out) + ".json").write_text(json.dumps(rows, indent=1))
    figure(rows, classes, str(out) + ".png")
    print(f"wrote {out}.txt, {out}.json and {out}.png")


if __name__ == "__main__":
    main()
