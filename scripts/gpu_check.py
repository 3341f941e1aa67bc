"""The device checks, in one short run: workspace throughput and batched against sequential planning.

For a machine with an accelerator and JAX for it already installed (no network needed):

    PYTHONUNBUFFERED=1 PYTHONPATH=.:scripts python3 scripts/gpu_check.py --out OUT_DIR [--quick]

1. Algorithm 1 (``dejax.compute_workspace``) on the paper's 200 × 200 × 400 grid and on a
   1000 × 1000 × 1000 grid (1e9 points): grid points per second, warm (the median of three
   runs after a compiling one; the 1e9 grid once, after the paper grid has compiled the kernel).
2. ``scripts/bench_refine.py``'s batched-against-sequential run: 100 side quintics of 0.5 s on
   the paper grid's workspace (``bench_refine.batch_phase``: forward check, Adam step, LM
   Jacobian and whole ``refine_batch``, medians of three interleaved rounds).

Writes ``OUT_DIR/gpu_check.txt`` (and ``gpu_check_batch.txt``), and prints the same. ``--quick``
runs small sizes (a 60 × 60 × 120 grid, 8 tasks) to check the script itself on a CPU.
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import statistics
import time

import jax

import dejax
from dejax.planning import refinement


def points_per_second(p, grid, repeats):
    """Median wall time of ``compute_workspace`` on ``grid`` (after one untimed run if repeats > 1) and points/s."""
    n = grid.n1 * grid.n2 * grid.na
    if repeats > 1:
        dejax.compute_workspace(p, grid)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ws = dejax.compute_workspace(p, grid)
        times.append(time.perf_counter() - t0)
    t = statistics.median(times)
    return ws, t, n / t


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="folder for gpu_check.txt and gpu_check_batch.txt")
    ap.add_argument("--quick", action="store_true", help="small sizes: check the script on a CPU")
    args = ap.parse_args()
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    p = dejax.Params()
    paper = dejax.Grid(60, 60, 120) if args.quick else dejax.Grid(200, 200, 400)
    big = dejax.Grid(100, 100, 100) if args.quick else dejax.Grid(1000, 1000, 1000)
    lines = [f"dejax gpu_check ({time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}): JAX {jax.__version__}, "
             f"backend {jax.default_backend()}, devices {[str(d) for d in jax.devices()]}, host {platform.node()}"]
    print(lines[0], flush=True)
    ws, t, rate = points_per_second(p, paper, 3)
    lines.append(f"workspace {paper.n1} x {paper.n2} x {paper.na}: {t:.3f} s, {rate:.3g} points/s, "
                 f"{len(ws['q'])} equilibria")
    print(lines[-1], flush=True)
    _, t, rate = points_per_second(p, big, 1)
    lines.append(f"workspace {big.n1} x {big.n2} x {big.na}: {t:.3f} s, {rate:.3g} points/s (target >= 1e9)")
    print(lines[-1], flush=True)
    (out / "gpu_check.txt").write_text("\n".join(lines) + "\n")
    import bench_refine  # scripts/ on the path

    bench_refine.batch_phase(p, ws, 8 if args.quick else 100, refinement.RefineConfig(max_iter=30),
                             out / "gpu_check")
    lines.append((out / "gpu_check_batch.txt").read_text().rstrip())
    (out / "gpu_check.txt").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'gpu_check.txt'}")


if __name__ == "__main__":
    main()
