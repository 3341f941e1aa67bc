"""Algorithm 1: every feasible equilibrium of eq. (5) on an (l1, l2, α) grid.

``compute_workspace`` returns a ``Workspace`` in memory; ``dejax.io.stream_workspace``
streams a large grid to HDF5 (bounded memory, resumable, sharded). The parts:
``_kernel`` (the vmapped search over grid lines), ``_grid`` (the grid and its
refinement lattice), ``_compute`` (the chunked driver and its sinks),
``_result`` (the ``Workspace``); Newton solves of single equilibria are
``dejax.model.solve_equilibrium`` and ``rest_pose``.
"""

from ._grid import Grid, Lattice
from ._kernel import (
    COUNT_KEYS, MIN_ROOT_BATCH, OUTSIDE_Q, RESIDUAL_TOL, ROOT_BATCH, ROOT_ITERATIONS, ROW_FIELDS, RootData,
    empty_rows, equilibrium_data, evaluate_lines, gzu_line, line_brackets, line_signs, root_batch, torque_scale,
)
from ._result import Workspace, check_workspace
from ._compute import (
    DEFAULT_CHUNK_POINTS, MAX_LEVELS, MemorySink, Sink, WorkspaceError, check_settings, compute_workspace, run,
)
from ..model import rest_pose, solve_equilibrium  # the statics of single equilibria, kept here too

__all__ = [
    "Grid", "Lattice", "COUNT_KEYS", "MIN_ROOT_BATCH", "OUTSIDE_Q", "RESIDUAL_TOL", "ROOT_BATCH",
    "ROOT_ITERATIONS", "ROW_FIELDS", "RootData", "empty_rows", "equilibrium_data", "evaluate_lines", "gzu_line",
    "line_brackets", "line_signs", "root_batch", "torque_scale", "Workspace", "check_workspace",
    "DEFAULT_CHUNK_POINTS", "MAX_LEVELS", "MemorySink", "Sink", "WorkspaceError", "check_settings",
    "compute_workspace", "run", "rest_pose", "solve_equilibrium",
]
