"""Lanes: a batch of tasks run through vmapped, jitted calls, a few tasks per call.

Each call takes at most ``lanes`` tasks, padded to a power of two (``bucket``), so that
a batch whose tasks finish one by one compiles only a few shapes. On the CPU the calls of
one batch run ``workers()`` at a time, one per core: one vmapped call runs on one core
(its scans are sequential), and JAX releases the GIL while it runs. Shared by
``planning.refinement`` (band tasks) and ``planning.input_space`` (input-space tasks).
"""

from __future__ import annotations

import concurrent.futures
import functools
import os
import threading
from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

MAX_WORKERS = 8
"""Most concurrent calls ``workers()`` picks by itself (``DEJAX_WORKERS`` may set more): one vmapped
call runs on one core, so calls on several threads use several cores (``docs/benchmarks.md``)."""


def env_workers() -> int | None:
    """``DEJAX_WORKERS`` as a positive integer, or None when it is not set (no backend is touched).

    Raises:
        ValueError: ``DEJAX_WORKERS`` is not a positive integer.
    """
    raw = os.environ.get("DEJAX_WORKERS", "").strip()
    if not raw:
        return None
    if not raw.isdigit() or int(raw) < 1:
        raise ValueError(f"DEJAX_WORKERS={raw!r} must be a positive integer (concurrent calls)")
    return int(raw)


@functools.cache
def workers() -> int:
    """Concurrent vmapped calls: ``DEJAX_WORKERS`` if set (``env_workers``), else on the CPU the
    cores this process may use (at most ``MAX_WORKERS``), else 1 (an accelerator runs one call
    at a time, and its lanes are cheap).

    Raises:
        ValueError: ``DEJAX_WORKERS`` is not a positive integer.
    """
    n = env_workers()
    if n is not None:
        return n
    if jax.default_backend() != "cpu":
        return 1
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(cores, MAX_WORKERS))


class _Pool(concurrent.futures.ThreadPoolExecutor):
    """A thread pool that counts the calls its workers are running (``running``)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.running = 0
        self._count = threading.Lock()

    def submit(self, fn, /, *args, **kwargs):
        def counted(*a, **k):
            with self._count:
                self.running += 1
            try:
                return fn(*a, **k)
            finally:
                with self._count:
                    self.running -= 1

        return super().submit(counted, *args, **kwargs)


_POOLS: dict[tuple[str, int], _Pool] = {}
_POOLS_LOCK = threading.Lock()


def pool(n: int, purpose: str = "lanes") -> concurrent.futures.ThreadPoolExecutor:
    """The process's pool of ``n`` worker threads for ``purpose`` (made on first use; ``shutdown`` ends it).

    A call that runs on one pool's worker must not wait on work queued to the same pool (its
    workers may all be waiting): work that itself runs lanes uses a pool of another purpose.
    """
    with _POOLS_LOCK:
        made = _POOLS.get((purpose, n))
        if made is None:
            made = _POOLS[(purpose, n)] = _Pool(n, thread_name_prefix=f"dejax-{purpose}")
        return made


def running() -> int:
    """Calls the worker pools are running now (a call cannot be interrupted: ``shutdown`` waits for it)."""
    with _POOLS_LOCK:
        return sum(executor.running for executor in _POOLS.values())


def shutdown() -> None:
    """Cancel the worker pools' queued calls and wait for their running ones (idempotent).

    A later call of the lanes starts new pools. ``dejax.cli.run`` calls this before it ends the
    process, so that no worker is still computing when JAX's exit handlers tear down its backend
    (after Ctrl-C or an error in one chunk, the main thread returns while workers may still run).
    """
    with _POOLS_LOCK:
        pools = list(_POOLS.values())
        _POOLS.clear()
    for executor in pools:
        executor.shutdown(wait=True, cancel_futures=True)


def bucket(k: int, b: int) -> int:
    """Lanes to run for k active tasks of b: the next power of two (at most b), so few shapes compile."""
    return min(b, 1 << max(k - 1, 0).bit_length())


def take(tree, idx):
    """The tasks ``idx`` of a stacked pytree (leading axis: task), as NumPy arrays.

    Indexed on the host: ``np.asarray`` of a JAX array is a cached view on the CPU (one copy
    to the host on an accelerator), and a NumPy gather costs microseconds. Indexing the JAX
    arrays would dispatch one gather per leaf, paid by every call of a batch
    (``docs/benchmarks.md``).
    """
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], tree)


def stack(items: list):
    """Pytrees stacked along a new leading axis (task), as NumPy arrays: the form ``take`` returns.

    A JAX array built from a Python scalar is weakly typed, and ``jit`` compiles a weakly and a
    strongly typed argument apart. So a batch stacked with ``jnp.stack`` and called directly,
    and the same batch called through ``take``, would compile every refinement function twice.
    NumPy arrays are strongly typed.
    """
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *items)


PAD_LANES = 4
"""On the CPU, a worker's last tasks are padded to their bucket only when that adds at most this many
lanes; otherwise they are split into power-of-two calls (``chunks``). A call has a fixed cost, its
scans' per-step overhead, of about 4–5 lanes' work on a CPU (``docs/benchmarks.md``)."""


def _call_sizes(share: int, cap: int, pad: int) -> list[int]:
    """Tasks per call for ``share`` tasks: full calls of ``cap``, then the rest padded to its bucket if
    that adds at most ``pad`` lanes, else split off power-of-two calls until it does."""
    sizes = [cap] * (share // cap)
    rest = share % cap
    while rest:
        b = bucket(rest, cap)
        if b - rest <= pad:
            sizes.append(rest)
            break
        sizes.append(b // 2)
        rest -= b // 2
    return sizes


def chunks(active: np.ndarray, b: int, lanes: int, parallel: int = 1,
           pad: int | None = None) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The active task indices in calls of at most ``lanes``, each padded to a bucket (by repeating its
    first task): yields ``(tasks, padded indices)``, the tasks in order, the largest calls first.

    The tasks are shared out equally over ``parallel`` calls at a time, and each share runs as full
    calls and then its rest (``_call_sizes``). With ``pad=None`` the rest is one call, padded to its
    bucket; on the CPU ``map_chunks`` passes ``PAD_LANES``. So on one worker 100 tasks in calls of 32
    run as 32 + 32 + 32 + 4 lanes, not as four parts of 25 each padded to 32 (128 lanes). On two they
    run as 32 + 16 + 2 on each worker, not as 32 + 32 on one and 32 + 4 on the other, and 5 tasks
    on two run as 3 + 2 (padded to 4 and 2).
    """
    cap = max(1, min(b, lanes))
    n = len(active)
    sizes = sorted((k for w in range(parallel)
                    for k in _call_sizes(n // parallel + (w < n % parallel), cap, cap if pad is None else pad)),
                   reverse=True)  # the largest first: the workers take the calls in turn and end together
    start = 0
    for k in sizes:
        part = active[start:start + k]
        start += k
        yield part, np.concatenate([part, np.full(bucket(k, cap) - k, part[0])])


def map_chunks(fn: Callable, ks: np.ndarray, b: int, lanes: int, *per_task):
    """``fn(task indices, *per-task pytrees)`` over the tasks ``ks`` of a batch of b, ``lanes`` at a time.

    Args:
        fn: a vmapped call ``(idx int[L], *pytrees with leading axis L) ↦ pytree with leading axis L``.
        ks: task indices, int[n].
        b, lanes: the batch size and the most tasks per call (each call is padded to a ``bucket``).
        per_task: pytrees of arrays aligned with ``ks`` (leading axis n), padded and passed on likewise.

    Returns:
        ``fn``'s outputs for the n tasks, as NumPy arrays (leading axis n). The calls run
        ``workers()`` at a time. That number changes only how the tasks are grouped into
        calls, which can change the rounding, not the result's maths.
    """
    n = workers()

    def call(part_pos):
        part, pos = part_pos
        out = fn(ks[pos], *(take(a, pos) for a in per_task))
        return jax.tree_util.tree_map(lambda x: np.asarray(x)[:len(part)], out)

    parts = list(chunks(np.arange(len(ks)), b, lanes, n, PAD_LANES if jax.default_backend() == "cpu" else None))
    outs = list(pool(n).map(call, parts)) if n > 1 and len(parts) > 1 else [call(c) for c in parts]
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *outs)


def over(fn: Callable, batch, b: int, lanes: int) -> Callable:
    """``(ks, θ[ks]) ↦ fn(θ[ks], batch[ks])`` for a vmapped, jitted ``fn(θ, tasks)`` over a stacked batch
    of b tasks, ``lanes`` at a time (``map_chunks``), as NumPy arrays."""
    def call(ks, theta):
        return map_chunks(lambda idx, t: fn(jnp.asarray(t), take(batch, idx)), ks, b, lanes, theta)

    return call


def descend(theta: np.ndarray, state, todo: np.ndarray, step: Callable, steps: int, record: Callable,
            progress: Callable | None = None):
    """Optimizer steps 0 … ``steps`` for the tasks ``todo`` of a batch, each stopping at its first success.

    Step ``it`` evaluates every running task at θ_it and moves it to θ_it+1, except a task that
    succeeds at θ_it (it stops there) and the last step (evaluated, not taken).

    Args:
        theta: start points, f64[B, ...].
        state: the optimizer states, stacked (leading axis B).
        todo: the tasks to run, bool[B].
        step: ``(ks, θ[ks], state[ks]) ↦ (θ', state', loss, success, aux)`` for the tasks ks (leading axis len(ks)).
        steps: the last step index.
        record: ``record(ks, it, loss, aux, θ[ks])``, called on every evaluation (θ: the evaluated iterates).
        progress: ``progress(it, success)`` after each step, if given.

    Returns:
        ``(θ, success bool[B], stop int[B], best θ, best loss f64[B])``: the iterates, which tasks
        succeeded, the step each stopped at (``steps`` if it never succeeded), and each task's
        iterate of lowest finite loss (its start point if none was finite).
    """
    theta = np.array(theta, float)
    state = jax.tree_util.tree_map(np.array, state)  # on the host: updated in place, taken with ``take``
    b = len(todo)
    running = np.array(todo, bool)
    success = np.zeros(b, bool)
    stop = np.full(b, steps)
    best, best_val = theta.copy(), np.full(b, np.inf)
    for it in range(steps + 1):
        ks = np.nonzero(running)[0]
        if not len(ks):
            break
        new, new_state, val, succ, aux = step(ks, theta[ks], take(state, ks))
        val, succ = np.asarray(val), np.asarray(succ, bool)
        record(ks, it, val, aux, theta[ks])
        better = np.isfinite(val) & (val < best_val[ks])
        best[ks[better]], best_val[ks[better]] = theta[ks[better]], val[better]
        success[ks[succ]], stop[ks[succ]], running[ks[succ]] = True, it, False
        if it < steps:
            move = ~succ
            theta[ks[move]] = np.asarray(new)[move]
            for s, n in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(new_state)):
                s[ks[move]] = np.asarray(n)[move]
        if progress is not None:
            progress(it, success)
    return theta, success, stop, best, best_val
