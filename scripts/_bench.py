"""Shared helpers of the benchmark scripts (run as ``python scripts/NAME.py``, so this directory is on the path)."""

from __future__ import annotations

import json
import pathlib
import time

import jax
import numpy as np


def median_time(fn, repeats: int) -> float:
    """Median wall time [s] of ``fn()`` over ``repeats`` runs, waiting for any JAX arrays it returns."""
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def interleaved_medians(ways, rounds: int) -> tuple[dict, dict]:
    """Median wall times [s] of several ways of doing the same work, timed in ``rounds`` rounds
    that run each way in turn, so that the machine's drift falls on every way alike.

    Args:
        ways: ``(key, context manager factory, fn)`` triples; ``fn()`` runs inside the context.
        rounds: how many times each way runs.

    Returns:
        ``({key: median s}, {key: fn()'s last result})``.
    """
    times: dict = {key: [] for key, _, _ in ways}
    last: dict = {}
    for _ in range(rounds):
        for key, where, fn in ways:
            with where():
                t0 = time.perf_counter()
                last[key] = jax.block_until_ready(fn())
                times[key].append(time.perf_counter() - t0)
    return {key: float(np.median(v)) for key, v in times.items()}, last


def write_outputs(stem: str, lines: list[str], data) -> None:
    """Print the table ``lines`` and write it to ``STEM.txt`` and ``data`` to ``STEM.json``."""
    text = "\n".join(lines)
    print(text)
    out = pathlib.Path(stem)
    out.parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(str(out) + ".txt").write_text(text + "\n")
    pathlib.Path(str(out) + ".json").write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {out}.txt and {out}.json")
