"""Benchmark of Algorithm 1: dejax against a NumPy baseline and the paper's literal loop.

All in one run, on the same grid, on this machine (medians of several warm
repeats; ratios are what to compare, since machines are shared and noisy):

* dejax: the jitted, vmapped, device-sharded Gzu evaluation over the grid
  lines, its signs as one byte per point, and the host's bracket test and
  ``nonzero`` of them
  (the hot loop of ``build_workspace``; the same work as the NumPy baseline
  below), and the whole pipeline
  (brackets, root refinement, feasibility, stability, HDF5 streaming);
* NumPy: a vectorized evaluation of ``Gzu(l1, l2, α)`` lambdified from a
  SymPy expression of the same model (``tests/reference.py``), with common
  sub-expression elimination — what a careful researcher without JAX writes;
* literal: the paper's per-point triple loop (Algorithm 1 as printed), each
  point computing ``Gz = AᵀG`` from the lambdified G and J, on a subsample,
  extrapolated to the grid;
* FLOPs per point from XLA's cost analysis and the achieved GFLOP/s;
* feasible equilibria per million evaluations, uniform grid against
  ``--refine K`` from a grid 2**K times coarser in l1 and l2;
* peak RSS of this process.

Usage: python scripts/bench_workspace.py [--grid N1 N2 NA] [--repeats R]
"""

import argparse
import itertools
import pathlib
import resource
import sys
import tempfile
import time

import numpy as np
import sympy as sp

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))

import jax  # noqa: E402

import dejax  # noqa: E402
from dejax import io, workspace  # noqa: E402
from _bench import median_time  # noqa: E402
from reference import sympy_potential  # noqa: E402


def numpy_baseline(p):
    """Vectorized NumPy Gzu from SymPy (cse), and per-point G and J for the literal loop."""
    (qx, qy, al), V, lengths = sympy_potential(p)
    l1, l2 = sp.symbols("l1 l2", positive=True)
    c1 = sp.Matrix([-p.b + p.a * sp.cos(al), p.a * sp.sin(al)])
    e = -2 * c1
    dist = sp.sqrt(e.dot(e))
    along = (l1**2 - l2**2 + dist**2) / (2 * dist)
    h = sp.sqrt(l1**2 - along**2)
    unit = e / dist
    normal = np.sign(p.b - p.a) * sp.Matrix([-unit[1], unit[0]])
    xy = c1 + along * unit + h * normal
    gzu = sp.diff(V.subs({qx: xy[0], qy: xy[1]}), al)
    vec = sp.lambdify((l1, l2, al), gzu, "numpy", cse=True)
    qmap = sp.lambdify((l1, l2, al), [xy[0], xy[1]], "math", cse=True)
    G = sp.lambdify((qx, qy, al), [sp.diff(V, x) for x in (qx, qy, al)], "math", cse=True)
    J = sp.lambdify((qx, qy, al), sp.Matrix(lengths).jacobian(sp.Matrix([qx, qy, al])).tolist(), "math", cse=True)
    return vec, qmap, G, J


def literal_loop(p, grid, qmap, G, J, n_points):
    """Algorithm 1 as printed: for l1, for l2, for α: z ∈ Q? Gzu = 0? Gza ∈ U? (per point)."""
    lam = grid.lam_values(grid.n1) * p.L1
    al = grid.alpha_values()
    pts = itertools.islice(itertools.product(lam, lam, al), n_points)
    t0 = time.perf_counter()
    prev = None
    for l1, l2, a in pts:
        try:
            x, y = qmap(l1, l2, a)
        except ValueError:  # outside Q
            prev = None
            continue
        Jz = np.vstack([np.array(J(x, y, a), dtype=float), [0.0, 0.0, 1.0]])
        Gz = np.linalg.solve(Jz.T, np.array(G(x, y, a)))  # Aᵀ G with A = Jz⁻¹
        if prev is not None and np.sign(prev) != np.sign(Gz[2]):
            _ = (Gz[:2] >= 0).all() and (Gz[:2] <= p.u_max).all()
        prev = Gz[2]
    return n_points / (time.perf_counter() - t0)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--grid", nargs=3, type=int, default=(100, 100, 400))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--literal-points", type=int, default=20000)
    ap.add_argument("--refine", type=int, default=3, help="levels for the refinement comparison")
    args = ap.parse_args()
    p = dejax.Params()
    grid = workspace.Grid(*args.grid)
    n = grid.points
    print(f"grid {grid.n1} x {grid.n2} x {grid.na} = {n:,} points; devices: {jax.devices()}")

    # dejax hot loop: Gzu over all lines, in chunks as build_workspace does.
    lattice = workspace.Lattice(grid, 0)
    nodes = lattice.level0()
    lpc = max(1, workspace.DEFAULT_CHUNK_POINTS // grid.na) * len(jax.devices())
    kern = workspace._compiled("lines")
    alpha = grid.alpha_values()
    chunks = [(lattice.lam(nodes[c:c + lpc, 0], 0) * p.L1, lattice.lam(nodes[c:c + lpc, 1], 1) * p.L1)
              for c in range(0, len(nodes), lpc)]

    def run_kernel():
        for l1, l2 in chunks:
            np.nonzero(workspace.line_brackets(np.asarray(kern(p, l1, l2, alpha))))

    run_kernel()
    t_kernel = median_time(run_kernel, args.repeats)
    l1, l2 = chunks[0]
    cost = kern.lower(p, l1, l2, alpha).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    flops_pt = cost.get("flops", float("nan")) / (len(l1) * grid.na)

    # dejax whole pipeline (to a temporary HDF5 file)
    with tempfile.TemporaryDirectory() as d:
        out = pathlib.Path(d) / "w.h5"
        io.stream_workspace(out, p, grid, quiet=True)
        t_pipe = median_time(lambda: io.stream_workspace(out, p, grid, quiet=True), max(2, args.repeats // 2))

    # NumPy baseline, same grid
    vec, qmap, G, J = numpy_baseline(p)
    lam = grid.lam_values(grid.n1) * p.L1
    L1g, L2g = np.meshgrid(lam, lam, indexing="ij")

    def run_numpy():
        with np.errstate(invalid="ignore"):
            for i in range(0, L1g.size, lpc):
                a = L1g.ravel()[i:i + lpc, None]
                b = L2g.ravel()[i:i + lpc, None]
                g = vec(a, b, alpha[None, :])
                s = np.sign(g)
                np.nonzero(s[:, :-1] * s[:, 1:] < 0)

    run_numpy()
    t_numpy = median_time(run_numpy, max(2, args.repeats // 2))
    r_literal = literal_loop(p, grid, qmap, G, J, args.literal_points)

    rate = {"dejax kernel": n / t_kernel, "dejax pipeline": n / t_pipe, "numpy (sympy lambdify)": n / t_numpy,
            "literal loop (extrapolated)": r_literal}
    print(f"{'method':30s} {'points/s':>14s} {'time for grid':>14s} {'kernel speed-up':>16s}")
    for k, v in rate.items():
        print(f"{k:30s} {v:14.3e} {n / v:13.2f}s {rate['dejax kernel'] / v:15.1f}x")
    print(f"pipeline vs numpy: {rate['dejax pipeline'] / rate['numpy (sympy lambdify)']:.1f}x; "
          f"pipeline vs literal loop: {rate['dejax pipeline'] / r_literal:.0f}x")
    print(f"XLA cost analysis: {flops_pt:.0f} FLOP/point; achieved {flops_pt * n / t_kernel / 1e9:.2f} GFLOP/s")
    # Adaptive refinement against a uniform grid of the same final (l1, l2) resolution.
    k = args.refine
    coarse = workspace.Grid(-(-(grid.n1 - 1) // 2**k) + 1, -(-(grid.n2 - 1) // 2**k) + 1, grid.na)
    fine = workspace.Grid((coarse.n1 - 1) * 2**k + 1, (coarse.n2 - 1) * 2**k + 1, grid.na)
    with tempfile.TemporaryDirectory() as d:
        cu = io.stream_workspace(pathlib.Path(d) / "u.h5", p, fine, quiet=True)
        cr = io.stream_workspace(pathlib.Path(d) / "r.h5", p, coarse, levels=k, quiet=True)
    for name, c, g in (("uniform", cu, fine), (f"refine {k}", cr, coarse)):
        print(f"{name:10s} grid {g.n1}x{g.n2}x{g.na}: {c['evaluated']:>12,} evaluations, {c['feasible']:>6,} feasible, "
              f"{1e6 * c['feasible'] / c['evaluated']:8.1f} feasible per million evaluations")
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
