"""Algorithm 1 over a whole grid: chunks of lines, adaptive refinement, and a sink for the rows."""

from __future__ import annotations

import json
from typing import Protocol

import jax
import numpy as np

from .. import _limits
from .._progress import Progress
from ..model import Params
from ._grid import Grid, Lattice, WorkspaceError
from ._kernel import COUNT_KEYS, ROW_FIELDS, evaluate_lines
from ._result import Workspace

DEFAULT_CHUNK_POINTS = 1 << 21
"""Grid points per chunk (≈ 2 M): bounds peak memory whatever the grid size."""

MAX_LEVELS = 12
"""Most adaptive refinement levels ``compute_workspace`` accepts."""


class Sink(Protocol):
    """Where ``run`` puts its rows. ``MemorySink`` keeps them; ``dejax.io`` streams them to HDF5.

    ``run`` calls ``start(settings)`` once; it returns the progress state to resume from (None: a
    fresh start). Then ``append(rows, state)`` after each chunk (rows in the ``ROW_FIELDS`` layout;
    ``state`` is the JSON-able progress to resume from), ``grid_index(level)`` when it subdivides
    around the feasible nodes of a level, and ``finish(counts)`` when the grid is done.
    """

    def start(self, settings: dict) -> dict | None: ...

    def append(self, rows: dict[str, np.ndarray], state: dict) -> None: ...

    def grid_index(self, level: int) -> np.ndarray: ...

    def finish(self, counts: dict) -> None: ...


class MemorySink:
    """A ``Sink`` that keeps every row in memory (``compute_workspace``)."""

    def __init__(self):
        self.parts: list[dict[str, np.ndarray]] = []
        self.settings: dict = {}
        self.counts: dict | None = None

    def start(self, settings: dict) -> None:
        self.settings = settings
        return None

    def append(self, rows, state) -> None:
        if len(rows["q"]):
            self.parts.append(rows)

    def rows(self) -> dict[str, np.ndarray]:
        from ._kernel import empty_rows

        parts = self.parts or [empty_rows()]
        return {name: np.concatenate([pt[name] for pt in parts]) for name in ROW_FIELDS}

    def grid_index(self, level: int) -> np.ndarray:
        r = self.rows()
        return r["grid_index"][r["level"] == level]

    def finish(self, counts: dict) -> None:
        self.counts = counts


def check_settings(grid: Grid, levels: int, shard: tuple[int, int], chunk_points: int) -> None:
    """Raise ``WorkspaceError`` for settings ``run`` cannot use.

    Besides the ranges below, the grid must fit the documented size limits and this machine's memory
    (``dejax._limits.check_grid_size``: the level-0 lattice and one chunk), checked before anything
    is allocated.
    """
    if not isinstance(grid, Grid):
        raise WorkspaceError(f"grid must be a dejax.Grid, got {type(grid).__name__}")
    for name, v in (("levels", levels), ("chunk_points", chunk_points)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise WorkspaceError(f"{name}={v!r} must be an integer")
    try:
        i_shard, n_shard = (int(x) if not isinstance(x, bool) and isinstance(x, (int, np.integer)) else None
                            for x in shard)
    except (TypeError, ValueError):
        raise WorkspaceError(f"shard {shard!r} must be a pair of integers (i, n)") from None
    if i_shard is None or n_shard is None:
        raise WorkspaceError(f"shard {shard!r} must be a pair of integers (i, n)")
    if not (0 <= i_shard < n_shard):
        raise WorkspaceError(f"shard {i_shard}/{n_shard} is invalid; need 0 <= I < N")
    if n_shard > 1 and levels:
        raise WorkspaceError("refinement levels cannot be combined with a shard (refinement needs the whole "
                             "grid); refine in a single process")
    if not 0 <= levels <= MAX_LEVELS:
        raise WorkspaceError(f"levels={levels} is out of range; allowed 0..{MAX_LEVELS}")
    if chunk_points < 1:
        raise WorkspaceError(f"chunk_points={chunk_points} must be >= 1")
    if n_shard > grid.n1 * grid.n2:
        raise WorkspaceError(f"shard count {n_shard} exceeds the grid's {grid.n1 * grid.n2} (l1, l2) lines")
    _limits.check_grid_size(grid.n1, grid.n2, grid.na, levels, chunk_points, len(jax.devices()), WorkspaceError)


def run(p: Params, grid: Grid, sink: Sink, *, levels: int = 0, shard: tuple[int, int] = (0, 1),
        chunk_points: int = DEFAULT_CHUNK_POINTS, quiet: bool = True,
        stop_after_chunks: int | None = None) -> dict:
    """Run Algorithm 1 over ``grid``, handing the feasible equilibria to ``sink`` chunk by chunk.

    Args:
        p: model parameters.
        grid: the (l1, l2, α) grid.
        sink: receives the rows (see ``Sink``); its ``start`` may resume an interrupted run.
        levels: adaptive refinement levels K: the (l1, l2) cells next to a feasible root are
            subdivided K times.
        shard: ``(i, n)``: compute only the level-0 blocks ``b ≡ i (mod n)``, for one process of a
            cluster job.
        chunk_points: grid points per chunk and device (bounds the memory).
        quiet: no progress bar.
        stop_after_chunks: stop after this many chunks, as an interruption would.

    Returns:
        The counts (dict); ``counts['complete']`` is False if stopped early.

    Raises:
        WorkspaceError: for settings that cannot be used (``check_settings``).
    """
    check_settings(grid, levels, shard, chunk_points)
    i_shard, n_shard = shard
    lattice = Lattice(grid, levels)
    # Chunks are sized per device: every device then runs the same program on the same shapes as a
    # single device would, so the results are bit-identical whatever the device count. Small grids
    # are split into at least 8 blocks so that padding stays small; the block size depends on the
    # grid only, never on the device count.
    ndev = len(jax.devices())
    lines_per_device = max(1, min(chunk_points // grid.na, -(-grid.n1 * grid.n2 // 8)))
    lines_per_chunk = lines_per_device * ndev
    settings = {"grid": grid.to_json(), "refine": levels, "shard": json.dumps([i_shard, n_shard]),
                "chunk_lines": lines_per_device}
    state = sink.start(settings) or {"level": 0, "blocks": 0, "rows": 0, "counts": dict.fromkeys(COUNT_KEYS, 0)}
    done_chunks = 0
    nodes = lattice.level0()
    evaluated = np.sort(lattice.encode(nodes))
    for level in range(levels + 1):
        if level > 0:
            # Nodes of this level follow deterministically from the rows of earlier levels.
            feasible_nodes = np.unique(sink.grid_index(level - 1)[:, :2], axis=0)
            nodes = lattice.children(feasible_nodes, level, evaluated)
            evaluated = np.union1d(evaluated, lattice.encode(nodes))
        if level < state["level"]:
            continue
        # Blocks of lines_per_device lines; a shard owns every n-th block of level 0; ndev blocks
        # make one chunk. Progress counts owned blocks, so neither depends on the device count.
        blocks = [nodes[c:c + lines_per_device] for c in range(0, len(nodes), lines_per_device)]
        mine = [b for k, b in enumerate(blocks) if level > 0 or k % n_shard == i_shard]
        start = state["blocks"] if level == state["level"] else 0
        bar = Progress(sum(len(b) for b in mine[start:]) * grid.na,
                       f"workspace level {level}" if levels else "workspace", "pt", quiet)
        for k in range(start, len(mine), ndev):
            group = mine[k:k + ndev]
            rows, counts = evaluate_lines(p, lattice, np.concatenate(group), level, pad_to=lines_per_chunk,
                                         block=lines_per_device)
            for key, v in counts.items():
                state["counts"][key] += v
            state.update(level=level, blocks=k + len(group), rows=state["rows"] + len(rows["q"]))
            sink.append(rows, state)
            bar.update(counts["evaluated"], f"{state['counts']['feasible']} feasible")
            done_chunks += 1
            if stop_after_chunks is not None and done_chunks >= stop_after_chunks:
                bar.close()
                return {**state["counts"], "complete": False}
        bar.close()
        state.update(level=level + 1, blocks=0)
    sink.finish(state["counts"])
    return {**state["counts"], "complete": True}


def compute_workspace(params: Params, grid: Grid | None = None, *, levels: int = 0,
                      shard: tuple[int, int] = (0, 1), chunk_points: int = DEFAULT_CHUNK_POINTS,
                      quiet: bool = True) -> Workspace:
    """Algorithm 1: every feasible equilibrium on an (l1, l2, α) grid, in memory.

    Args:
        params: model parameters.
        grid: the search grid (default ``Grid()``, the paper's ranges on 200 × 200 × 400).
        levels: adaptive refinement levels (cells next to a feasible root subdivided this often).
        shard: ``(i, n)``: only shard i of n (cluster jobs; see ``dejax.io.merge_workspaces``).
        chunk_points: grid points per chunk and device (bounds the memory).
        quiet: no progress bar on stderr.

    Returns:
        A ``Workspace``; ``.save(path)`` writes it to HDF5. To stream a large grid to a file
        instead (bounded memory, resumable), use ``dejax.io.stream_workspace``.

    Raises:
        WorkspaceError: for settings that cannot be used.
    """
    from .._cache import enable_cache

    enable_cache()
    grid = Grid() if grid is None else grid
    sink = MemorySink()
    counts = run(params, grid, sink, levels=levels, shard=shard, chunk_points=chunk_points, quiet=quiet)
    counts.pop("complete")
    return Workspace(rows=sink.rows(), params=params, grid=grid, levels=levels, shard=tuple(shard),
                     counts=counts, chunk_lines=sink.settings["chunk_lines"])
