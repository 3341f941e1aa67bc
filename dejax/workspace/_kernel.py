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
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import model
from .._optimise.programs import Programs
from ..model import Array, Params, collocated
from ._grid import Lattice


ROW_FIELDS = {
    # name: (trailing shape, dtype)
    "q": ((3,), "f8"),
    "z": ((3,), "f8"),
    "u": ((2,), "f8"),
    "voltage": ((2,), "f8"),
    "stable": ((), "bool"),
    "stiffness_eigenvalues": ((3,), "f8"),
    "residual": ((), "f8"),
    "grid_index": ((3,), "i8"),
    "level": ((), "i1"),
}
"""One row per feasible equilibrium: q [m, m, rad], z [m, m, rad], u [N],
voltage [V], stability (all eigenvalues of K(q, u) positive), the eigenvalues
of K, the relative equilibrium residual, the grid lattice index
``(I1, I2, ia)`` and the refinement level."""


def empty_rows() -> dict[str, np.ndarray]:
    """Zero rows in the layout of ``ROW_FIELDS``."""
    return {name: np.zeros((0, *tail), dtype=dtype) for name, (tail, dtype) in ROW_FIELDS.items()}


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
"""Fixed Illinois iterations per root (every vmapped lane does the same work). On the default
grid fewer already reach round-off (``docs/benchmarks.md``); 16 leave margin. A root that still
misses ``RESIDUAL_TOL`` is counted as unconverged, never stored."""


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


PROGRAMS = Programs(maxsize=2)
"""The two jitted kernels of Algorithm 1 (``_compiled``)."""


def _compiled(kind: str):
    """The jitted kernel ``kind``, built once per process (``_build``)."""
    return PROGRAMS.get(kind, lambda: _build(kind))


def _build(kind: str):
    """The jitted kernels.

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
        layout of ``ROW_FIELDS``, and a dict of counts.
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
            q=r.q[k], z=r.z[k], u=r.u[k], voltage=model.voltage_from_input(p, np.asarray(r.u[k])),
            stable=r.eig[k, 0] > 0.0, stiffness_eigenvalues=r.eig[k], residual=r.residual[k],
            grid_index=np.stack([nodes[li[k], 0], nodes[li[k], 1], ai[k]], axis=-1).astype(np.int64),
            level=np.full(k.size, level, dtype=np.int8),
        )
    if not rows:
        rows = empty_rows()
    return rows, counts
