"""Lanes: a batch of tasks run through vmapped, jitted calls, a few tasks per call.

Each call takes at most ``lanes`` tasks, padded to a power of two (``bucket``), so that
a batch whose tasks finish one by one compiles only a few shapes. Shared by ``refine``
(band tasks) and ``crossing`` (input-space tasks).
"""

from __future__ import annotations

from typing import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np


def bucket(k: int, b: int) -> int:
    """Lanes to run for k active tasks of b: the next power of two (at most b), so few shapes compile."""
    return min(b, 1 << max(k - 1, 0).bit_length())


def take(tree, idx):
    """The tasks ``idx`` of a stacked pytree (leading axis: task)."""
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def chunks(active: np.ndarray, b: int, lanes: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The active task indices in calls of ``lanes`` (the last one of the rest), each padded to a
    bucket (by repeating its first task): yields ``(tasks, padded indices)``.

    Full calls first, not equal parts: 100 tasks in calls of 32 run as 32 + 32 + 32 + 4 lanes,
    not as four parts of 25 each padded to 32 (128 lanes).
    """
    for i in range(0, len(active), lanes):
        part = active[i:i + lanes]
        k = len(part)
        yield part, np.concatenate([part, np.full(bucket(k, min(b, lanes)) - k, part[0])])


def map_chunks(fn: Callable, ks: np.ndarray, b: int, lanes: int, *per_task):
    """``fn(task indices, *per-task pytrees)`` over the tasks ``ks`` of a batch of b, ``lanes`` at a time.

    Args:
        fn: a vmapped call ``(idx int[L], *pytrees with leading axis L) ↦ pytree with leading axis L``.
        ks: task indices, int[n].
        b, lanes: the batch size and the most tasks per call (each call is padded to a ``bucket``).
        per_task: pytrees of arrays aligned with ``ks`` (leading axis n), padded and passed on likewise.

    Returns:
        ``fn``'s outputs for the n tasks, as NumPy arrays (leading axis n).
    """
    outs = []
    for part, pos in chunks(np.arange(len(ks)), b, lanes):
        out = fn(ks[pos], *(take(a, pos) for a in per_task))
        outs.append(jax.tree_util.tree_map(lambda x, k=len(part): np.asarray(x)[:k], out))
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
        record: ``record(ks, it, loss, aux)``, called on every evaluation.
        progress: ``progress(it, success)`` after each step, if given.

    Returns:
        ``(θ, success bool[B], stop int[B], best θ, best loss f64[B])``: the iterates, which tasks
        succeeded, the step each stopped at (``steps`` if it never succeeded), and each task's
        iterate of lowest finite loss (its start point if none was finite).
    """
    theta = np.array(theta, float)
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
        record(ks, it, val, aux)
        better = np.isfinite(val) & (val < best_val[ks])
        best[ks[better]], best_val[ks[better]] = theta[ks[better]], val[better]
        success[ks[succ]], stop[ks[succ]], running[ks[succ]] = True, it, False
        if it < steps:
            move = ~succ
            theta[ks[move]] = np.asarray(new)[move]
            state = jax.tree_util.tree_map(lambda s, n: s.at[ks[move]].set(np.asarray(n)[move]), state, new_state)
        if progress is not None:
            progress(it, success)
    return theta, success, stop, best, best_val
