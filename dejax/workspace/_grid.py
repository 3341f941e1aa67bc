"""The (l1, l2, α) search grid of Algorithm 1 and its refinement lattice."""

from __future__ import annotations

import dataclasses as _dc
import json as _json
from typing import NamedTuple

import numpy as np


class WorkspaceError(ValueError):
    """Settings that cannot produce a workspace, or a workspace that cannot be used (a user error)."""


@_dc.dataclass(frozen=True)
class Grid:
    """The (l1, l2, α) search grid of Algorithm 1 (paper eq. 4).

    Attributes:
        lam_lo, lam_hi: range of the DEA stretches ``l_i/L1`` [-] (both DEAs).
            Paper: 1.1 … 1.7.
        alpha_lo_deg, alpha_hi_deg: range of α [degrees]. Paper: −25° … 25°.
        n1, n2, na: number of grid values of l1, l2 and α (each 2 … ``dejax._limits.MAX_GRID_COUNT``).

    Every bound must be finite; 1 < ``lam_lo`` < ``lam_hi`` ≤ ``dejax._limits.MAX_STRETCH`` and
    −90 < ``alpha_lo_deg`` < ``alpha_hi_deg`` < 90.

    Raises:
        WorkspaceError: a count or bound outside these limits.
    """

    n1: int = 200
    n2: int = 200
    na: int = 400
    lam_lo: float = 1.1
    lam_hi: float = 1.7
    alpha_lo_deg: float = -25.0
    alpha_hi_deg: float = 25.0

    def __post_init__(self):
        from .. import _limits

        for name in ("n1", "n2", "na"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 2:
                raise WorkspaceError(f"grid count {name}={v!r} must be an integer >= 2")
            if v > _limits.MAX_GRID_COUNT:
                raise WorkspaceError(f"grid count {name}={v!r} is too large; allowed 2 .. {_limits.MAX_GRID_COUNT}")
        for name in ("lam_lo", "lam_hi", "alpha_lo_deg", "alpha_hi_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise WorkspaceError(f"grid bound {name}={v!r} must be a number")
            if not np.isfinite(v):
                raise WorkspaceError(f"grid bound {name}={v!r} must be finite")
        if not (self.lam_lo > 1.0):
            raise WorkspaceError(f"stretch lower bound {self.lam_lo!r} must be > 1 (a DEA cannot be slack)")
        if not (self.lam_hi > self.lam_lo):
            raise WorkspaceError(f"stretch range [{self.lam_lo!r}, {self.lam_hi!r}] is inverted or empty")
        if self.lam_hi > _limits.MAX_STRETCH:
            raise WorkspaceError(f"stretch upper bound {self.lam_hi!r} is too large; allowed up to {_limits.MAX_STRETCH:g}")
        if not (-90.0 < self.alpha_lo_deg < self.alpha_hi_deg < 90.0):
            raise WorkspaceError(
                f"alpha range [{self.alpha_lo_deg!r}, {self.alpha_hi_deg!r}] deg must be increasing inside (-90, 90)")

    @property
    def points(self) -> int:
        return self.n1 * self.n2 * self.na

    def lam_values(self, n: int) -> np.ndarray:
        return np.linspace(self.lam_lo, self.lam_hi, n)

    def alpha_values(self) -> np.ndarray:
        """The α grid [rad]."""
        return np.radians(np.linspace(self.alpha_lo_deg, self.alpha_hi_deg, self.na))

    def to_dict(self) -> dict:
        return _dc.asdict(self)

    def to_json(self) -> str:
        return _json.dumps(self.to_dict(), sort_keys=True)


class Lattice(NamedTuple):
    """Integer lattice of (l1, l2) line positions: level-0 nodes sit at multiples of ``2**refine``."""

    grid: Grid
    refine: int

    @property
    def step(self) -> int:
        return 1 << self.refine

    @property
    def size(self) -> tuple[int, int]:
        return ((self.grid.n1 - 1) * self.step + 1, (self.grid.n2 - 1) * self.step + 1)

    def lam(self, index: np.ndarray, axis: int) -> np.ndarray:
        n = (self.grid.n1, self.grid.n2)[axis]
        return self.grid.lam_lo + index * (self.grid.lam_hi - self.grid.lam_lo) / ((n - 1) * self.step)

    def encode(self, nodes: np.ndarray) -> np.ndarray:
        return nodes[:, 0].astype(np.int64) * self.size[1] + nodes[:, 1]

    def level0(self) -> np.ndarray:
        i1, i2 = np.meshgrid(np.arange(self.grid.n1) * self.step, np.arange(self.grid.n2) * self.step,
                             indexing="ij")
        return np.stack([i1.ravel(), i2.ravel()], axis=-1).astype(np.int64)

    def children(self, feasible: np.ndarray, level: int, evaluated: np.ndarray) -> np.ndarray:
        """Level-``level`` nodes: subdivide the cells (of the previous spacing) touching a feasible node.

        Args:
            feasible: lattice nodes (I1, I2) with a feasible root, int[K, 2].
            level: the level being built (≥ 1).
            evaluated: sorted encoded nodes already evaluated.

        Returns:
            New nodes in lexicographic order, int[M, 2].
        """
        coarse = 1 << (self.refine - level + 1)
        fine = coarse // 2
        size = np.array(self.size)
        corners = (feasible[:, None, :] - coarse * np.array([[0, 0], [0, 1], [1, 0], [1, 1]])[None]).reshape(-1, 2)
        corners = corners[np.all((corners >= 0) & (corners + coarse < size), axis=1)]
        offsets = fine * np.array([[i, j] for i in range(3) for j in range(3)])
        nodes = np.unique((corners[:, None, :] + offsets[None]).reshape(-1, 2), axis=0)
        if nodes.size == 0:
            return nodes.reshape(0, 2)
        return nodes[~np.isin(self.encode(nodes), evaluated)]
