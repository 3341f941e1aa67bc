"""The result of Algorithm 1: the feasible equilibria of one robot on one grid."""

from __future__ import annotations

import dataclasses
import os
from typing import Mapping

import numpy as np

from ..model import Params
from ._grid import Grid, WorkspaceError


@dataclasses.dataclass(frozen=True, eq=False)
class Workspace:
    """Every feasible equilibrium found on a grid, with what produced it.

    Attributes:
        rows: one array per field of ``ROW_FIELDS`` (``q``, ``z``, ``u``, ``voltage``, ``stable``,
            ``stiffness_eigenvalues``, ``residual``, ``grid_index``, ``level``), N rows each.
        params: the robot the equilibria belong to.
        grid: the search grid.
        levels: adaptive refinement levels used.
        shard: ``(i, n)``: the shard these rows are (``(0, 1)`` for a whole workspace).
        counts: how many grid points, sign changes, roots, … were evaluated and kept.
        chunk_lines: grid lines per chunk and device (shards of one job must agree on it).
    """

    rows: Mapping[str, np.ndarray]
    params: Params
    grid: Grid
    levels: int = 0
    shard: tuple[int, int] = (0, 1)
    counts: Mapping[str, int] = dataclasses.field(default_factory=dict)
    chunk_lines: int = 0

    @property
    def q(self) -> np.ndarray:
        """Equilibrium configurations ``[qx, qy, α]`` [m, m, rad], f64[N, 3]."""
        return self.rows["q"]

    @property
    def u(self) -> np.ndarray:
        """Static inputs [N], f64[N, 2], inside ``U = [0, û]²``."""
        return self.rows["u"]

    @property
    def stable(self) -> np.ndarray:
        """Whether each equilibrium is stable (``K(q, u)`` positive definite), bool[N]."""
        return self.rows["stable"]

    @property
    def complete(self) -> bool:
        """True for a whole workspace, False for one shard of a cluster job."""
        return tuple(self.shard) == (0, 1)

    def __len__(self) -> int:
        return len(self.rows["q"])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[name]

    def alpha_range_deg(self) -> tuple[float, float]:
        """The smallest and largest α of the equilibria [deg]."""
        a = np.degrees(self.q[:, 2])
        return float(a.min()), float(a.max())

    def save(self, path: str | os.PathLike) -> None:
        """Write the workspace to HDF5 (atomically), readable by ``dejax.load_workspace``."""
        from ..io import save_workspace  # the I/O layer, imported only when asked to write

        save_workspace(path, self)


def check_workspace(ws: Workspace, params: Params | None = None) -> None:
    """Raise ``WorkspaceError`` for a workspace that cannot be planned on.

    Args:
        ws: the workspace.
        params: when given, the robot the caller plans for: it must be the workspace's.
    """
    if not ws.complete:
        i, n = ws.shard
        raise WorkspaceError(f"the workspace is shard {i}/{n} of a cluster job, not a whole workspace; merge the "
                             "shards first ('dejax workspace-merge' or dejax.io.merge_workspaces)")
    if len(ws) == 0:
        raise WorkspaceError("the workspace holds no feasible equilibrium (0 rows); widen the grid's stretch or "
                             "alpha range, or check the parameters")
    if params is not None and ws.params != params:
        diff = sorted(k for k, v in params.to_dict().items() if ws.params.to_dict()[k] != v)
        raise WorkspaceError(f"the workspace was computed for other parameters than those given (differs in: "
                             f"{', '.join(diff)}); compute it for these parameters")
