"""The batch drivers shared by both planners (dejax._optimise.lanes, dejax._optimise.lm.run), on small problems with
known answers."""

from typing import NamedTuple

import numpy as np
import optax
import jax
import jax.numpy as jnp

from dejax._optimise import lanes as _lanes, lm as _lm


def test_chunks_fill_full_calls_and_pad_the_rest_to_a_power_of_two():
    parts = list(_lanes.chunks(np.arange(100), 100, 32))
    assert [len(t) for t, _ in parts] == [32, 32, 32, 4] and [len(i) for _, i in parts] == [32, 32, 32, 4]
    assert np.array_equal(np.concatenate([t for t, _ in parts]), np.arange(100))
    (t, idx), = _lanes.chunks(np.array([3, 9, 11, 40, 41]), 100, 32)  # 5 tasks: padded to 8 with task 3
    assert list(t) == [3, 9, 11, 40, 41] and list(idx) == [3, 9, 11, 40, 41, 3, 3, 3]
    assert [len(i) for _, i in _lanes.chunks(np.arange(6), 6, 32)] == [6]  # never more lanes than tasks


def test_chunks_split_a_small_batch_over_the_workers():
    parts = list(_lanes.chunks(np.array([3, 9, 11, 40, 41]), 100, 32, parallel=2))
    assert [list(t) for t, _ in parts] == [[3, 9, 11], [40, 41]] and [len(i) for _, i in parts] == [4, 2]
    assert [len(t) for t, _ in _lanes.chunks(np.arange(3), 100, 32, parallel=8)] == [1, 1, 1]


def test_chunks_share_a_batch_equally_over_the_workers():
    # 100 tasks on two workers, calls of 32: 32 + 16 + 2 lanes each (the rest split, since padding
    # 18 tasks to 32 would add 14 lanes, more than pad = 4), the largest calls first, so that two
    # workers taking the calls in turn end with 50 lanes each. The tasks stay in order.
    parts = list(_lanes.chunks(np.arange(100), 100, 32, parallel=2, pad=4))
    assert [len(t) for t, _ in parts] == [32, 32, 16, 16, 2, 2] and all(len(t) == len(i) for t, i in parts)
    assert np.array_equal(np.concatenate([t for t, _ in parts]), np.arange(100))
    load = [0, 0]
    for t, i in parts:  # what two threads taking the next call when free would run
        load[load.index(min(load))] += len(i)
    assert load == [50, 50]
    # A rest within pad of its bucket is padded: 70 tasks on two are 32 + 3 (padded to 4) each;
    # without pad it is one padded call per share, as on an accelerator.
    assert [len(i) for _, i in _lanes.chunks(np.arange(70), 70, 32, parallel=2, pad=4)] == [32, 32, 4, 4]
    assert [len(i) for _, i in _lanes.chunks(np.arange(100), 100, 32, parallel=2)] == [32, 32, 32, 32]
    assert [len(i) for _, i in _lanes.chunks(np.arange(84), 84, 32, pad=4)] == [32, 32, 16, 4]


def test_map_chunks_on_workers_equals_one_worker(monkeypatch):
    # Six calls of one task each on three threads: the same outputs, in task order, as on one.
    seen = set()

    def fn(idx, x):
        import threading
        seen.add(threading.current_thread().name)
        return {"k": idx, "y": np.sin(x)}

    ks = np.arange(6)[::-1]
    outs = []
    for n in (1, 3):
        monkeypatch.setattr(_lanes, "workers", lambda n=n: n)
        outs.append(_lanes.map_chunks(fn, ks, 6, 1, np.arange(6.0)))
    assert all(np.array_equal(outs[0][k], outs[1][k]) for k in ("k", "y"))
    assert list(outs[1]["k"]) == list(ks) and any(name.startswith("dejax-lanes") for name in seen)


def test_workers_reads_dejax_workers(monkeypatch):
    for raw, want in (("3", 3), (" 1 ", 1)):
        monkeypatch.setenv("DEJAX_WORKERS", raw)
        _lanes.workers.cache_clear()
        assert _lanes.workers() == want
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv("DEJAX_WORKERS", bad)
        _lanes.workers.cache_clear()
        try:
            _lanes.workers()
        except ValueError as exc:
            assert repr(bad) in str(exc) and "positive integer" in str(exc)
        else:
            raise AssertionError(f"DEJAX_WORKERS={bad!r} was accepted")
    monkeypatch.delenv("DEJAX_WORKERS")
    _lanes.workers.cache_clear()
    assert 1 <= _lanes.workers() <= _lanes.MAX_WORKERS


def test_map_chunks_returns_the_real_tasks_only(monkeypatch):
    monkeypatch.setattr(_lanes, "workers", lambda: 1)
    calls = []

    def fn(idx, x):
        calls.append(len(idx))
        return {"k": idx, "y": 2.0 * x}

    ks = np.array([7, 2, 5, 0, 9])
    out = _lanes.map_chunks(fn, ks, 10, 4, np.arange(5.0))
    assert calls == [4, 1] and list(out["k"]) == list(ks) and list(out["y"]) == [0.0, 2.0, 4.0, 6.0, 8.0]


def _rosenbrock(th):
    """Residuals of Rosenbrock's function, f64[..., 2], and their Jacobian, f64[..., 2, 2]."""
    x, y = th[..., 0], th[..., 1]
    r = np.stack([10.0 * (y - x**2), 1.0 - x], axis=-1)
    j = np.stack([np.stack([-20.0 * x, 10.0 * np.ones_like(x)], -1),
                  np.stack([-np.ones_like(x), np.zeros_like(x)], -1)], -2)
    return r, j


def test_levenberg_marquardt_batch_solves_each_task_as_alone():
    # Rosenbrock from three starts (minimum at (1, 1), loss 0). Success: loss < 1e-20. Each task
    # reaches the minimum; the batch's iterates and stop steps equal one-task runs; a task not
    # run keeps its start; a task whose residual is not finite stalls at once.
    starts = np.array([[-1.2, 1.0], [0.5, -0.3], [2.0, 2.0], [np.nan, 0.0]])

    def run(th, todo):
        trials = []

        class Aux(NamedTuple):
            success: np.ndarray

        def jacobian(ks, t):
            r, j = _rosenbrock(t)
            return j, (r, None)

        def evaluate(ks, t):
            r, _ = _rosenbrock(t)
            val = np.sum(r**2, axis=1)
            return val, Aux(val < 1e-20)

        out = _lm.run(th, todo, jacobian, evaluate, 5, 200, lambda ks, it, acc, v, a, th: trials.append((list(ks), it)))
        return out, trials

    (theta, ok, stop), _ = run(starts, np.array([True, True, False, True]))
    assert ok.tolist() == [True, True, False, False]
    assert np.abs(theta[:2] - 1.0).max() < 1e-9 and np.array_equal(theta[2], starts[2])
    assert stop[2] == 5 and stop[3] == 5  # not run; stalled before its first trial
    for k in (0, 1):
        (t1, ok1, s1), _ = run(starts[k:k + 1], np.array([True]))
        assert ok1[0] and s1[0] == stop[k] and np.array_equal(t1[0], theta[k])


def test_descend_stops_each_task_at_its_first_success():
    # Gradient descent (optax.sgd) on (θ − c)², per task c; success: |θ − c| < 0.1. Task 0 starts
    # there (stops at step 0, never moved), task 1 needs a few steps, task 2 is not run.
    c = np.array([[1.0], [3.0], [5.0]])
    opt = optax.sgd(0.25)
    th0 = np.array([[1.05], [0.0], [0.0]])

    def step(ks, th, st):
        g = 2.0 * (th - c[ks])
        upd, st2 = jax.vmap(opt.update)(jnp.asarray(g), st)
        val = np.sum((th - c[ks]) ** 2, axis=1)
        return th + np.asarray(upd), st2, val, np.sqrt(val) < 0.1, val

    seen = []
    theta, ok, stop, best, best_val = _lanes.descend(th0, jax.vmap(opt.init)(jnp.asarray(th0)),
                                                     np.array([True, True, False]), step, 20,
                                                     lambda ks, it, v, a, th: seen.append((it, list(ks))))
    assert ok.tolist() == [True, True, False] and stop[0] == 0 and theta[0, 0] == 1.05
    # task 1: θ_k = 3 (1 − 0.5^k), within 0.1 of 3 first at k = 5
    assert stop[1] == 5 and abs(theta[1, 0] - 3.0 * (1 - 0.5**5)) < 1e-12
    assert seen[0] == (0, [0, 1]) and seen[1] == (1, [1]) and theta[2, 0] == 0.0 and best_val[2] == np.inf
    assert abs(best_val[1] - (3.0 * 0.5**5) ** 2) < 1e-12


def test_descend_keeps_each_tasks_adam_state_as_alone():
    # Adam on (θ − c)² per task, success |θ − c| < 0.05: the tasks stop at different steps, and
    # each one's iterates (and so its state: moments and count) match a one-task optax loop.
    c = np.array([[1.0], [-2.0], [0.5]])
    opt = optax.adam(0.2)

    def step(ks, th, st):
        g = 2.0 * (th - c[ks])
        upd, st2 = jax.vmap(opt.update)(jnp.asarray(g), st)
        val = np.sum((th - c[ks]) ** 2, axis=1)
        return th + np.asarray(upd), st2, val, np.sqrt(val) < 0.05, val

    th0 = np.zeros((3, 1))
    theta, ok, stop, _, _ = _lanes.descend(th0, jax.vmap(opt.init)(jnp.asarray(th0)), np.ones(3, bool), step, 200,
                                           lambda *a: None)
    for k in range(3):
        th, st = jnp.zeros(1), opt.init(jnp.zeros(1))
        for it in range(201):
            if abs(float(th[0]) - c[k, 0]) < 0.05:
                break
            upd, st = opt.update(2.0 * (th - c[k]), st)
            th = th + upd
        assert ok[k] and stop[k] == it and abs(theta[k, 0] - float(th[0])) < 1e-12, (k, stop[k], it)
    assert len(set(stop.tolist())) == 3  # three different stops: the masked state updates are exercised


def test_take_indexes_on_the_host():
    tree = {"a": jnp.arange(12.0).reshape(6, 2), "b": np.arange(6)}
    out = _lanes.take(tree, np.array([4, 1, 1]))
    assert all(isinstance(x, np.ndarray) for x in out.values())
    assert np.array_equal(out["a"], np.asarray(tree["a"])[[4, 1, 1]]) and list(out["b"]) == [4, 1, 1]


def test_a_stacked_batch_and_its_taken_tasks_compile_once():
    # Leaves built from Python scalars (weakly typed JAX arrays) are stacked as strongly typed NumPy
    # arrays, the form `take` returns: a jitted call on the stacked batch and on tasks taken from it
    # compiles one executable, not two (a weak and a strong float64 are distinct jit keys).
    items = [{"x": jnp.asarray(1.5), "k": jnp.asarray(k)} for k in range(3)]
    assert jax.typeof(items[0]["x"]).weak_type  # the case the test is about
    batch = _lanes.stack(items)
    assert all(isinstance(x, np.ndarray) for x in batch.values())
    assert batch["x"].dtype == np.float64 and list(batch["k"]) == [0, 1, 2]
    f = jax.jit(lambda t: t["x"] * t["k"])
    f(batch)
    f(_lanes.take(batch, np.array([2, 0, 1])))
    assert f._cache_size() == 1
    f(jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *items))  # what stacking with jnp.stack gave
    assert f._cache_size() == 2


def test_shutdown_waits_for_running_calls_and_cancels_queued_ones():
    import threading
    import time

    pool = _lanes.pool(1)
    started, done = threading.Event(), []

    def slow():
        started.set()
        time.sleep(0.2)
        done.append(1)

    running, queued = pool.submit(slow), pool.submit(slow)
    started.wait(5.0)
    assert _lanes.running() == 1  # what dejax.cli.run reports it waits for
    _lanes.shutdown()
    assert running.done() and done == [1]  # waited for the running call
    assert queued.cancelled()  # and dropped the queued one
    assert _lanes.pool(1) is not pool  # a later call gets a new pool
    _lanes.shutdown()
    assert _lanes.running() == 0
