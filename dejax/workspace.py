"""Static workspace: every feasible equilibrium of eq. (5) — Algorithm 1.

The paper's triple loop becomes one jitted, vmapped evaluation of the
unactuated row ``Gzu(l1, l2, α) = ∂V(q(z))/∂α`` over chunks of grid lines
(fixed l1, l2; all α), sharded across the visible JAX devices:

1. sign changes of Gzu between neighbouring α samples (both inside Q)
   bracket the equilibria of that line;
2. each bracket is refined by a fixed-iteration Illinois solve (every vmapped
   lane does the same work) to ``|Gzu| ≤ 1e-10 · a Σ|DEA tension|``;
3. the actuated rows give the input ``u = Gza``; the point is feasible when
   ``u ∈ U = [0, û]²``; it is mapped to q and classified by the eigenvalues
   of ``K(q, u)``.

Results stream to HDF5 chunk by chunk (bounded memory), under a temporary
name, with enough bookkeeping to resume. ``refine=K`` then subdivides, K
times, only the (l1, l2) cells next to a feasible root.
"""

from __future__ import annotations

import dataclasses as _dc
import functools
import json as _json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import model
from .model import collocated
from .model import Array, Params


def solve_equilibrium(p: Params, q_guess: Array, u: Array, iterations: int = 50) -> Array:
    """Newton's method on ``G(q) − J(q)ᵀu = 0`` from a guess (fixed iterations).

    Converges to the nearest equilibrium, stable or not. Use it for isolated
    points; Algorithm 1 (``evaluate_grid``) finds all of them.

    Args:
        p: model parameters.
        q_guess: starting configuration, f64[3].
        u: constant input, f64[2] [N].
        iterations: Newton steps (quadratic convergence; 50 is generous).

    Returns:
        The equilibrium configuration, f64[3].
    """
    def residual(q):
        return model.generalized_force(p, q) - model.actuation_jacobian(p, q).T @ u

    def step(q, _):
        return q - jnp.linalg.solve(jax.jacfwd(residual)(q), residual(q)), None

    q, _ = jax.lax.scan(step, q_guess, None, length=iterations)
    return q


def rest_pose(p: Params, side: int) -> Array:
    """A 0 V equilibrium: ``side = +1`` tilted with qx > 0 (α < 0), ``−1`` mirrored, ``0`` straight.

    The straight pose is unstable for the default (bistable) robot.
    """
    guess = {1: [0.4 * p.Lb, 0.9 * p.Lb, -0.42], -1: [-0.4 * p.Lb, 0.9 * p.Lb, 0.42], 0: [0.0, p.Lb, 0.0]}[side]
    return solve_equilibrium(p, jnp.array(guess), jnp.zeros(2))


# --------------------------------------------------------------------------
# Algorithm 1: the vectorized equilibrium search
# --------------------------------------------------------------------------

@_dc.dataclass(frozen=True)
class Grid:
    """The (l1, l2, α) search grid of Algorithm 1 (paper eq. 4).

    Attributes:
        lam_lo, lam_hi: range of the DEA stretches ``l_i/L1`` [-] (both DEAs).
            Paper: 1.1 … 1.7.
        alpha_lo_deg, alpha_hi_deg: range of α [degrees]. Paper: −25° … 25°.
        n1, n2, na: number of grid values of l1, l2 and α (each ≥ 2).
    """

    n1: int = 200
    n2: int = 200
    na: int = 400
    lam_lo: float = 1.1
    lam_hi: float = 1.7
    alpha_lo_deg: float = -25.0
    alpha_hi_deg: float = 25.0

    def __post_init__(self):
        for name in ("n1", "n2", "na"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 2:
                raise ValueError(f"grid count {name}={v!r} must be an integer >= 2")
        if not (self.lam_lo > 1.0):
            raise ValueError(f"stretch lower bound {self.lam_lo!r} must be > 1 (a DEA cannot be slack)")
        if not (self.lam_hi > self.lam_lo):
            raise ValueError(f"stretch range [{self.lam_lo!r}, {self.lam_hi!r}] is inverted or empty")
        if not (-90.0 < self.alpha_lo_deg < self.alpha_hi_deg < 90.0):
            raise ValueError(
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


def gzu_line(p: Params, l1: Array, l2: Array, alpha: Array, cos_a: Array | None = None,
             sin_a: Array | None = None) -> tuple[Array, Array]:
    """Unactuated row of eq. (5), ``Gzu = ∂V(q(z))/∂α``, at one grid point.

    One forward-mode derivative of the potential along α at fixed DEA
    lengths: the paper's "critical points of the potential with respect to
    α". At fixed ``l1, l2`` the DEA energy is constant, so only the backbone
    and gravity enter: this is exact, cheaper, and avoids cancelling the
    large DEA forces (≈ 2.5 N) against each other. ``cos α`` and ``sin α``
    may be passed in (computed once per α by the grid code); their tangents
    along α are ``−sin α`` and ``cos α``.

    Returns:
        ``(gzu, valid)``: the value [N m] and the Q mask.
    """
    if cos_a is None:
        cos_a, sin_a = jnp.cos(alpha), jnp.sin(alpha)

    def v_along(a, c, s):
        q, valid = collocated.q_of_z_trig(p, l1, l2, a, c, s)
        return model.beam_energy(p, q) + p.m * p.g * q[1], valid

    (_, valid), (gzu, _) = jax.jvp(v_along, (alpha, cos_a, sin_a),
                                   (jnp.ones_like(alpha), -sin_a, cos_a))
    return gzu, valid


def torque_scale(p: Params, q: Array) -> Array:
    """Scale of ``Gzu`` for relative tolerances: ``a · Σ|DEA tension|`` [N m]."""
    return p.a * model.force_scale(p, q)


ROOT_ITERATIONS = 16
"""Fixed Illinois iterations per root. Measured on the default 16 M-point grid:
10 iterations already give every root a relative residual ≤ 4e-15 (all 505
feasible, none unconverged); 16 leave margin. A root that still misses
``RESIDUAL_TOL`` is counted as unconverged, never stored."""


def _refine_root(p: Params, l1, l2, a_lo, a_hi, iterations: int):
    """Illinois false position on ``Gzu(l1, l2, ·)`` in ``[a_lo, a_hi]``, fixed iterations.

    Every lane does the same work, so it vmaps without divergence. The
    bracket is kept, so the result never leaves it.
    """
    def f(a):
        return gzu_line(p, l1, l2, a)[0]

    f_lo, f_hi = f(a_lo), f(a_hi)

    def body(_, s):
        a0, f0, a1, f1, side = s
        denom = f1 - f0
        a_fp = jnp.where(denom != 0, a1 - f1 * (a1 - a0) / jnp.where(denom != 0, denom, 1.0), 0.5 * (a0 + a1))
        a_new = jnp.clip(a_fp, jnp.minimum(a0, a1), jnp.maximum(a0, a1))
        f_new = f(a_new)
        same = jnp.sign(f_new) == jnp.sign(f1)
        # root in [a0, a_new] when f_new has f1's sign: replace a1; Illinois halves f0
        # when the same end is kept twice in a row.
        a0n = jnp.where(same, a0, a1)
        f0n = jnp.where(same, jnp.where(side == 1, 0.5 * f0, f0), f1)
        side_n = jnp.where(same, 1, -1)
        done = f_new == 0
        return (jnp.where(done, a_new, a0n), jnp.where(done, 0.0, f0n),
                a_new, f_new, side_n)

    init = (a_lo, f_lo, a_hi, f_hi, jnp.array(0))
    a0, f0, a1, f1, _ = jax.lax.fori_loop(0, iterations, body, init)
    return jnp.where(jnp.abs(f1) <= jnp.abs(f0), a1, a0)


class RootData(NamedTuple):
    """Equilibria at refined roots (one row per root), see ``equilibrium_data``."""

    alpha: Array
    q: Array
    z: Array
    u: Array
    valid: Array
    residual: Array
    eig: Array


def equilibrium_data(p: Params, l1, l2, a_lo, a_hi, iterations: int = ROOT_ITERATIONS) -> RootData:
    """Refine one bracketed root of Gzu and evaluate the equilibrium there.

    Returns:
        alpha [rad]; q, z f64[3]; ``u = Gza`` f64[2] [N]; Q mask;
        ``residual = |Gzu| / torque_scale`` [-], which equals
        ``‖[G − Jᵀu]_xy, [G − Jᵀu]_α / a‖ / Σ|DEA tension|`` because
        ``G − Jᵀu = e3 Gzu`` exactly (``Aᵀ = [J; e3ᵀ]⁻ᵀ``); eigenvalues of ``K(q, u)`` f64[3],
        ascending.
    """
    alpha = _refine_root(p, l1, l2, a_lo, a_hi, iterations)
    z = jnp.stack([l1, l2, alpha])
    q, valid = collocated.q_of_z(p, z)
    gz = collocated.gz_of_z(p, z)
    eig = jnp.linalg.eigvalsh(model.stiffness(p, q, gz[:2]))
    return RootData(alpha, q, z, gz[:2], valid, jnp.abs(gz[2]) / torque_scale(p, q), eig)


# --------------------------------------------------------------------------
# The chunked, sharded, resumable driver
# --------------------------------------------------------------------------

RESIDUAL_TOL = 1e-10
"""Required relative residual of a refined root (see ``equilibrium_data``)."""

COUNT_KEYS = ("evaluated", "outside_q", "sign_changes", "roots_outside_q",
              "unconverged", "infeasible", "feasible", "lines")


def _mesh():
    devices = np.array(jax.devices())
    return jax.sharding.Mesh(devices, ("lines",))


OUTSIDE_Q = 2
"""``line_signs`` code of a grid point outside Q."""


def line_signs(gz: Array, valid: Array) -> Array:
    """Sign of Gzu per grid point as int8: −1, 0 or +1 in Q, ``OUTSIDE_Q`` outside."""
    return jnp.where(valid, jnp.sign(gz), OUTSIDE_Q).astype(jnp.int8)


def line_brackets(signs: np.ndarray) -> np.ndarray:
    """Brackets of roots of Gzu along α from ``line_signs``: bool[..., NA − 1].

    Interval k of a line brackets a root when both ends lie in Q and Gzu
    changes sign across it, or is exactly zero at its left end.
    """
    lo, hi = signs[..., :-1], signs[..., 1:]
    return (lo != OUTSIDE_Q) & (hi != OUTSIDE_Q) & ((lo * hi < 0) | (lo == 0))


@functools.cache
def _compiled(kind: str):
    """The jitted kernels, built once per process.

    ``"lines"``: the int8 sign codes of Gzu (``line_signs``) over a batch of grid
    lines, sharded across all devices.
    ``"roots"``: root refinement and equilibrium data, on one device.
    """
    mesh = _mesh()
    lanes = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("lines"))
    rep = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    if kind == "lines":
        def line(p, l1, l2, alpha):
            c, s = jnp.cos(alpha), jnp.sin(alpha)  # once per α, shared by all lines
            gz, valid = jax.vmap(lambda a, b: jax.vmap(gzu_line, in_axes=(None, None, None, 0, 0, 0))(
                p, a, b, alpha, c, s))(l1, l2)
            # One byte per point leaves the device; the bracket test needs the
            # neighbour along α, and fused here it would compute Gzu twice.
            return line_signs(gz, valid)

        out = jax.jit(line, in_shardings=(rep, lanes, lanes, rep), out_shardings=lanes)
    else:
        fn = jax.vmap(equilibrium_data, in_axes=(None, 0, 0, 0, 0))
        # Roots are few (≈ 0.4 % of the points): refined on one device in
        # fixed-size batches, so the program, hence every bit, is the same
        # whatever the device count.
        out = jax.jit(fn)
    return out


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


ROOT_BATCH = 4096
"""Roots are refined in batches of at most this size."""

MIN_ROOT_BATCH = 256
"""Smallest root batch: fewer roots are padded to a power of two ≥ this, so
there are at most five compilations (256 … 4096) and little padding."""


def root_batch(n_roots: int) -> int:
    """Batch size for ``n_roots`` roots: the next power of two in [MIN_ROOT_BATCH, ROOT_BATCH]."""
    return int(min(ROOT_BATCH, max(MIN_ROOT_BATCH, 1 << max(0, n_roots - 1).bit_length())))


def _refine_roots(p: Params, l1, l2, a_lo, a_hi) -> RootData:
    """``equilibrium_data`` of every bracket, in padded batches of ``root_batch`` size (host arrays)."""
    nr = len(l1)
    batch = root_batch(nr)
    take = np.concatenate([np.arange(nr), np.zeros(-nr % batch, dtype=np.int64)])
    parts = [_compiled("roots")(p, l1[t], l2[t], a_lo[t], a_hi[t]) for t in np.split(take, len(take) // batch)]
    return jax.tree_util.tree_map(lambda *x: np.concatenate([np.asarray(y) for y in x])[:nr], *parts)


def evaluate_lines(p: Params, lattice: Lattice, nodes: np.ndarray, level: int, pad_to: int | None = None,
                   block: int | None = None):
    """Algorithm 1 on a batch of grid lines.

    Args:
        p: model parameters.
        lattice: the grid lattice.
        nodes: lattice coordinates (I1, I2) of the lines, int[C, 2].
        level: refinement level recorded in the rows.
        pad_to: pad the batch to this many lines (reuses one compilation).
        block: lines per device block. Roots are refined block by block, so
            that batch sizes, hence every bit, do not depend on how many
            blocks (devices) share a chunk. Default: all lines.

    Returns:
        ``(rows, counts)``: the feasible equilibria as a dict of arrays in the
        layout of ``io.EQUILIBRIA_FIELDS``, and a dict of counts.
    """
    ndev = len(jax.devices())
    grid = lattice.grid
    alpha = grid.alpha_values()
    c = len(nodes)
    cp = -(-max(c, pad_to or 0) // ndev) * ndev
    l1 = np.zeros(cp)
    l2 = np.zeros(cp)
    l1[:c] = lattice.lam(nodes[:, 0], 0) * p.L1
    l2[:c] = lattice.lam(nodes[:, 1], 1) * p.L1
    l1[c:], l2[c:] = l1[0], l2[0]
    signs = np.asarray(_compiled("lines")(p, l1, l2, alpha))[:c]
    li, ai = np.nonzero(line_brackets(signs))
    counts = dict.fromkeys(COUNT_KEYS, 0)
    counts.update(evaluated=c * grid.na, outside_q=int(np.count_nonzero(signs == OUTSIDE_Q)),
                  sign_changes=int(li.size), lines=c)
    rows = {}
    if li.size:
        edges = np.searchsorted(li, np.arange(0, c, block or c)[1:])
        r = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *[
            _refine_roots(p, l1[li[t]], l2[li[t]], alpha[ai[t]], alpha[ai[t] + 1])
            for t in np.split(np.arange(li.size), edges) if t.size])
        u_ok = np.all((r.u >= 0.0) & (r.u <= float(p.u_max)), axis=1)
        conv = r.residual <= RESIDUAL_TOL
        keep = r.valid & u_ok & conv
        counts.update(roots_outside_q=int((~r.valid).sum()), unconverged=int((r.valid & ~conv).sum()),
                      infeasible=int((r.valid & conv & ~u_ok).sum()), feasible=int(keep.sum()))
        k = np.nonzero(keep)[0]
        rows = dict(
            q=r.q[k], z=r.z[k], u=r.u[k], voltage=np.asarray(model.voltage_from_input(p, r.u[k])),
            stable=r.eig[k, 0] > 0.0, stiffness_eigenvalues=r.eig[k], residual=r.residual[k],
            grid_index=np.stack([nodes[li[k], 0], nodes[li[k], 1], ai[k]], axis=-1).astype(np.int64),
            level=np.full(k.size, level, dtype=np.int8),
        )
    if not rows:
        from .io import EQUILIBRIA_FIELDS
        rows = {name: np.zeros((0, *tail), dtype=dtype) for name, (tail, dtype) in EQUILIBRIA_FIELDS.items()}
    return rows, counts


DEFAULT_CHUNK_POINTS = 1 << 21
"""Grid points per chunk (≈ 2 M): bounds peak memory whatever the grid size."""


class WorkspaceError(ValueError):
    """Settings that cannot produce a workspace (reported as a user error)."""


def build_workspace(p: Params, grid: Grid, out, *, refine: int = 0, shard: tuple[int, int] = (0, 1),
                    resume: bool = False, chunk_points: int = DEFAULT_CHUNK_POINTS,
                    quiet: bool = False, stop_after_chunks: int | None = None) -> dict:
    """Run Algorithm 1 over ``grid`` and stream the feasible equilibria to HDF5.

    Args:
        p: model parameters.
        grid: the (l1, l2, α) grid.
        out: output path; written as ``out.partial`` and renamed when complete.
        refine: adaptive refinement levels K (cells next to a feasible root
            are subdivided K times in l1 and l2).
        shard: ``(i, n)``: compute only the level-0 blocks ``b ≡ i (mod n)``, for
            one process of a cluster job; merge with ``merge_workspaces``.
        resume: continue ``out.partial`` from its last finished chunk.
        chunk_points: grid points per chunk and device (memory bound).
        quiet: no progress bar.
        stop_after_chunks: stop (leaving the partial file) after this many
            chunks; used to test resumption.

    Returns:
        The counts (dict); ``counts['complete']`` is False if stopped early.
    """
    import h5py

    from . import io
    from ._progress import Progress

    i_shard, n_shard = shard
    if not (0 <= i_shard < n_shard):
        raise WorkspaceError(f"shard {i_shard}/{n_shard} is invalid; need 0 <= I < N")
    if n_shard > 1 and refine:
        raise WorkspaceError("--refine cannot be combined with --shard (refinement needs the whole grid); "
                             "refine in a single process")
    if refine < 0 or refine > 12:
        raise WorkspaceError(f"refine={refine} is out of range; allowed 0..12")
    out = io.check_writable(out)
    tmp = io.partial_path(out)
    lattice = Lattice(grid, refine)
    # Chunks are sized per device: every device then runs the same program on
    # the same shapes as a single device would, so the results are bit-identical
    # whatever the device count.
    ndev = len(jax.devices())
    # Small grids are split into at least 8 blocks so that padding stays small;
    # the block size depends on the grid only, never on the device count.
    lines_per_device = max(1, min(chunk_points // grid.na, -(-grid.n1 * grid.n2 // 8)))
    lines_per_chunk = lines_per_device * ndev
    if chunk_points < 1:
        raise WorkspaceError(f"chunk_points={chunk_points} must be >= 1")
    settings = {"grid": grid.to_json(), "refine": refine, "shard": _json.dumps([i_shard, n_shard]),
                "chunk_lines": lines_per_device}

    state = {"level": 0, "blocks": 0, "rows": 0, "counts": dict.fromkeys(COUNT_KEYS, 0)}
    if resume and tmp.exists():
        try:
            f = h5py.File(tmp, "a")
        except OSError:
            raise WorkspaceError(f"cannot resume: partial file {str(tmp)!r} is unreadable "
                                 "(killed mid-write?); delete it and start again") from None
        mismatch = [k for k, v in settings.items() if str(f.attrs.get(k)) != str(v)]
        if f.attrs.get("params") != p.to_json():
            mismatch.append("params")
        if mismatch or "progress" not in f.attrs:
            f.close()
            raise WorkspaceError(f"cannot resume {str(tmp)!r}: it was made with other settings "
                                 f"({', '.join(mismatch) or 'no progress record'}); drop --resume to start over")
        state = _json.loads(f.attrs["progress"])
        io.truncate_rows(f["equilibria"], state["rows"])
    else:
        f = h5py.File(tmp, "w")
        io.write_header(f, p, **settings)
        io.create_equilibria(f)
    g = f["equilibria"]
    done_chunks = 0
    try:
        nodes = lattice.level0()
        evaluated = np.sort(lattice.encode(nodes))
        for level in range(refine + 1):
            if level > 0:
                # Nodes of this level follow deterministically from the rows of earlier levels.
                # (after a resume the file was truncated to its last finished chunk)
                lev = g["level"][()]
                gi = g["grid_index"][()]
                feasible_nodes = np.unique(gi[lev == level - 1][:, :2], axis=0)
                nodes = lattice.children(feasible_nodes, level, evaluated)
                evaluated = np.union1d(evaluated, lattice.encode(nodes))
            if level < state["level"]:
                continue
            # Blocks of lines_per_device lines; a shard owns every n-th block of
            # level 0; ndev blocks make one chunk. Progress counts owned blocks,
            # so neither depends on the device count.
            blocks = [nodes[c:c + lines_per_device] for c in range(0, len(nodes), lines_per_device)]
            mine = [b for k, b in enumerate(blocks) if level > 0 or k % n_shard == i_shard]
            start = state["blocks"] if level == state["level"] else 0
            bar = Progress(sum(len(b) for b in mine[start:]) * grid.na,
                           f"workspace level {level}" if refine else "workspace", "pt", quiet)
            for k in range(start, len(mine), ndev):
                group = mine[k:k + ndev]
                rows, counts = evaluate_lines(p, lattice, np.concatenate(group), level, pad_to=lines_per_chunk,
                                             block=lines_per_device)
                io.append_rows(g, rows)
                for key, v in counts.items():
                    state["counts"][key] += v
                state.update(level=level, blocks=k + len(group), rows=int(g["q"].shape[0]))
                f.attrs["progress"] = _json.dumps(state)
                f.flush()
                bar.update(counts["evaluated"], f"{state['counts']['feasible']} feasible")
                done_chunks += 1
                if stop_after_chunks is not None and done_chunks >= stop_after_chunks:
                    bar.close()
                    return {**state["counts"], "complete": False}
            bar.close()
            state.update(level=level + 1, blocks=0)
            f.attrs["progress"] = _json.dumps(state)
        del f.attrs["progress"]
        f.attrs["counts"] = _json.dumps(state["counts"])
        f.attrs["created"] = io.now_iso()
    finally:
        f.close()
    io.finalize(out)
    return {**state["counts"], "complete": True}


def merge_workspaces(paths, out) -> dict:
    """Merge the shard files of one cluster job into a single workspace file.

    The shards must share parameters, grid and shard count, and cover every
    shard index exactly once. The result equals (dataset by dataset) the
    file of a single-process run.
    """
    import h5py

    from . import io

    if not paths:
        raise WorkspaceError("no shard files given")
    out = io.check_writable(out)
    metas, parts = [], []
    for path in paths:
        try:
            with h5py.File(path, "r") as f:
                metas.append({k: f.attrs.get(k) for k in ("params", "grid", "refine", "shard", "chunk_lines",
                                                           "counts")})
                parts.append({name: f["equilibria"][name][()] for name in io.EQUILIBRIA_FIELDS})
        except (OSError, KeyError):
            raise WorkspaceError(f"shard file {str(path)!r} is missing, unreadable or not a workspace") from None
    first = metas[0]
    for path, m in zip(paths, metas):
        if m["counts"] is None:
            raise WorkspaceError(f"shard file {str(path)!r} is incomplete")
        for key in ("params", "grid", "refine", "chunk_lines"):
            if m[key] != first[key]:
                raise WorkspaceError(f"shard file {str(path)!r} differs from {str(paths[0])!r} in {key}")
    shards = sorted(_json.loads(m["shard"])[0] for m in metas)
    n = _json.loads(first["shard"])[1]
    if shards != list(range(n)):
        raise WorkspaceError(f"shards present {shards} do not cover 0..{n - 1} exactly once")
    rows = {name: np.concatenate([pt[name] for pt in parts]) for name in io.EQUILIBRIA_FIELDS}
    gi = rows["grid_index"]
    order = np.lexsort((gi[:, 2], gi[:, 1], gi[:, 0]))
    rows = {k: v[order] for k, v in rows.items()}
    counts = dict.fromkeys(COUNT_KEYS, 0)
    for m in metas:
        for k, v in _json.loads(m["counts"]).items():
            counts[k] += v
    tmp = io.partial_path(out)
    with h5py.File(tmp, "w") as f:
        io.write_header(f, io.params_of_json(first["params"]), grid=first["grid"], refine=int(first["refine"]),
                        shard=_json.dumps([0, 1]), chunk_lines=int(first["chunk_lines"]))
        io.append_rows(io.create_equilibria(f), rows)
        f.attrs["counts"] = _json.dumps(counts)
    io.finalize(out)
    return counts
