"""Documented limits on numeric inputs, shared by the command line and the Python API.

Every number a user gives (a task, a grid, a planner option) is checked here
before any array is allocated or any program compiled; the limits and what
they are tied to (the plan step, memory, run time) are listed in
``docs/api.md``. The checks raise the caller's error type (``PlanningError``,
``WorkspaceError``), each a ``ValueError``, with one line naming the value and
what is allowed. This module imports nothing heavy (no JAX).
"""

from __future__ import annotations

import math
import numbers
import os

PLAN_DT_S = 1e-4
"""The plan and closed-loop sample step [s] (``dejax.simulate.DEFAULT_DT``)."""

MIN_DURATION_S = 0.01
"""Shortest task duration [s]: 100 samples at ``PLAN_DT_S``."""

MAX_DURATION_S = 60.0
"""Longest task duration [s]: 600 000 samples at ``PLAN_DT_S``."""

MIN_SAMPLES_PER_PERIOD = 20
"""A sine needs at least this many samples per period at ``PLAN_DT_S``."""

MAX_FREQUENCY_HZ = 1.0 / (MIN_SAMPLES_PER_PERIOD * PLAN_DT_S)
"""Highest sine frequency [Hz]: 500 Hz, i.e. ``MIN_SAMPLES_PER_PERIOD`` samples per period."""

MAX_ALPHA_DEG = 90.0
"""Every angle a task reaches (start, end, centre ± amplitude) lies strictly inside ±90° [deg]."""

MIN_MOVE_DEG = 0.01
"""Smallest α move a task may ask for [deg]: a quintic's |end − start|, a sine's |amplitude|."""

MAX_ITER = 10_000
"""Most planner iterations (``max_iter``)."""

MAX_SEED = 2**32 - 1
"""Largest random-retry seed (seeds are integers 0 … ``MAX_SEED``)."""

PLAN_BYTES_PER_SAMPLE = 4096
"""Host memory estimate of one task's planning and tracking per sample [bytes] (gradient rollouts
included); a plan, or a batch, whose estimate exceeds the machine's memory is refused."""

MAX_GRID_COUNT = 1_000_000
"""Most values of l1, l2 or α in a grid."""

MAX_STRETCH = 10.0
"""Largest DEA stretch ``l_i/L1`` a grid may search (the lower bound is > 1: a DEA cannot be slack)."""

MAX_GRID_POINTS = 10**12
"""Most (l1, l2, α) grid points of one workspace (the run time this implies: ``docs/api.md``)."""

LATTICE_BYTES_PER_LINE = 64
"""Host memory of the level-0 lattice per (l1, l2) grid line [bytes]: its nodes (int64[n1·n2, 2]),
their encoding and the sorted copy."""

WORKSPACE_BYTES_PER_POINT = 512
"""Host memory estimate of Algorithm 1 per grid point of one chunk [bytes]."""

MAX_LATTICE_NODES = 2**62
"""The refined lattice's node count ``((n1−1)·2^K+1)·((n2−1)·2^K+1)`` must stay below this (int64 codes)."""


def memory_limit_bytes() -> int:
    """The memory this process can use [bytes]: physical memory, or a smaller cgroup limit."""
    limit = 1 << 62
    try:
        limit = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        pass
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                text = f.read().strip()
        except OSError:
            continue
        if text.isdigit():
            limit = min(limit, int(text))
    return limit


def gib(nbytes: float) -> str:
    """A byte count in GiB, for messages."""
    return f"{nbytes / 2**30:.3g} GiB"


def check_memory(estimate: float, what: str, error: type = ValueError) -> None:
    """Raise ``error`` when ``estimate`` bytes exceed ``memory_limit_bytes()``; the message holds both."""
    limit = memory_limit_bytes()
    if estimate > limit:
        raise error(f"{what} needs an estimated {gib(estimate)} of memory, more than the {gib(limit)} this "
                    "machine has; make it smaller")


def _number(name: str, value, error: type) -> float:
    if isinstance(value, (bool, str, bytes)) or not (isinstance(value, numbers.Real) or hasattr(value, "__float__")):
        raise error(f"{name}={value!r} must be a number")
    try:
        value = float(value)
    except OverflowError:
        raise error(f"{name}={str(value)[:12]}... is out of range; a finite number is required") from None
    except (TypeError, ValueError):
        raise error(f"{name}={value!r} must be a number") from None
    if not math.isfinite(value):
        raise error(f"{name}={value!r} must be finite")
    return value


def check_duration(duration_s, error: type = ValueError) -> float:
    """A task duration [s] in [``MIN_DURATION_S``, ``MAX_DURATION_S``]."""
    t = _number("duration_s", duration_s, error)
    if not t > 0:
        raise error(f"duration_s={duration_s!r} must be > 0")
    if not MIN_DURATION_S <= t <= MAX_DURATION_S:
        raise error(f"duration_s={duration_s!r} is out of range; allowed {MIN_DURATION_S:g} .. {MAX_DURATION_S:g} s "
                    f"({PLAN_DT_S:g} s samples)")
    return t


def check_angle(name: str, value_deg, error: type = ValueError) -> float:
    """An angle [deg] strictly inside ±``MAX_ALPHA_DEG``."""
    a = _number(name, value_deg, error)
    if not abs(a) < MAX_ALPHA_DEG:
        raise error(f"{name}={value_deg!r} deg is out of range; allowed strictly inside -{MAX_ALPHA_DEG:g} .. "
                    f"{MAX_ALPHA_DEG:g} deg")
    return a


def check_quintic(alpha_start_deg, alpha_end_deg, duration_s, error: type = ValueError) -> None:
    """The limits of a rest-to-rest move (``dejax.Quintic``)."""
    a0 = check_angle("alpha_start_deg", alpha_start_deg, error)
    a1 = check_angle("alpha_end_deg", alpha_end_deg, error)
    check_duration(duration_s, error)
    if abs(a1 - a0) < MIN_MOVE_DEG:
        raise error(f"alpha_end_deg={alpha_end_deg!r} is within {MIN_MOVE_DEG:g} deg of alpha_start_deg="
                    f"{alpha_start_deg!r}; a move must change alpha by at least {MIN_MOVE_DEG:g} deg")


def check_sine(amplitude_deg, frequency_hz, duration_s, center_deg, error: type = ValueError) -> None:
    """The limits of a swing (``dejax.Sine``)."""
    amp = _number("amplitude_deg", amplitude_deg, error)
    f = _number("frequency_hz", frequency_hz, error)
    if not f > 0:
        raise error(f"frequency_hz={frequency_hz!r} must be > 0")
    if f > MAX_FREQUENCY_HZ:
        raise error(f"frequency_hz={frequency_hz!r} is too high; allowed up to {MAX_FREQUENCY_HZ:g} Hz "
                    f"({MIN_SAMPLES_PER_PERIOD} samples per period at the {PLAN_DT_S:g} s step)")
    check_duration(duration_s, error)
    c = check_angle("center", center_deg, error)
    if abs(amp) < MIN_MOVE_DEG:
        raise error(f"amplitude_deg={amplitude_deg!r} is too small; a swing needs |amplitude| >= {MIN_MOVE_DEG:g} "
                    "deg (to hold a pose, plan no task)")
    if not abs(c) + abs(amp) < MAX_ALPHA_DEG:
        raise error(f"amplitude_deg={amplitude_deg!r} about center={center_deg!r} reaches beyond "
                    f"+-{MAX_ALPHA_DEG:g} deg; need |center| + |amplitude| < {MAX_ALPHA_DEG:g}")


def plan_samples(duration_s: float) -> int:
    """Samples of a plan of ``duration_s`` at ``PLAN_DT_S``."""
    return math.ceil(duration_s / PLAN_DT_S) + 1


def check_plan_memory(durations_s, error: type = ValueError) -> None:
    """Refuse a plan (or a batch) whose memory estimate (``PLAN_BYTES_PER_SAMPLE``) exceeds the machine's."""
    durations_s = list(durations_s)
    samples = sum(plan_samples(t) for t in durations_s)
    what = "the plan" if len(durations_s) == 1 else f"the batch of {len(durations_s)} tasks"
    check_memory(samples * PLAN_BYTES_PER_SAMPLE, f"{what} ({samples} samples at {PLAN_DT_S:g} s)", error)


def check_max_iter(max_iter, error: type = ValueError) -> None:
    """``max_iter``: None (the planner's default) or an integer 0 … ``MAX_ITER``."""
    if max_iter is None:
        return
    if isinstance(max_iter, bool) or not isinstance(max_iter, numbers.Integral):
        raise error(f"max_iter={max_iter!r} must be an integer 0 .. {MAX_ITER}")
    if not 0 <= int(max_iter) <= MAX_ITER:
        raise error(f"max_iter={max_iter!r} is out of range; allowed 0 .. {MAX_ITER}")


def check_seed(seed, error: type = ValueError) -> None:
    """A random-retry seed: an integer 0 … ``MAX_SEED``."""
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise error(f"seed={seed!r} must be an integer 0 .. {MAX_SEED}")
    if not 0 <= int(seed) <= MAX_SEED:
        raise error(f"seed={seed!r} is out of range; allowed 0 .. {MAX_SEED}")


def check_grid_size(n1: int, n2: int, na: int, levels: int, chunk_points: int, ndev: int = 1,
                    error: type = ValueError) -> None:
    """Refuse a grid too large for this machine's memory or for ``MAX_GRID_POINTS``, before allocating.

    What Algorithm 1 holds at once: the level-0 lattice (``LATTICE_BYTES_PER_LINE`` per (l1, l2)
    line, ``n1·n2`` lines) and one chunk of ``max(chunk_points // na, 1) · na`` points per device
    (``WORKSPACE_BYTES_PER_POINT`` each).
    """
    for name, n in (("n1", n1), ("n2", n2), ("na", na)):
        if n > MAX_GRID_COUNT:
            raise error(f"grid count {name}={n} is too large; allowed 2 .. {MAX_GRID_COUNT}")
    nodes = ((n1 - 1) * (1 << levels) + 1) * ((n2 - 1) * (1 << levels) + 1)
    if nodes >= MAX_LATTICE_NODES:
        raise error(f"grid {n1} x {n2} refined {levels} times has {nodes:.3g} lattice nodes; allowed below "
                    f"{float(MAX_LATTICE_NODES):.3g} (fewer lines or levels)")
    lines = n1 * n2
    chunk = max(1, chunk_points // na) * na * ndev
    estimate = lines * LATTICE_BYTES_PER_LINE + min(chunk, lines * na) * WORKSPACE_BYTES_PER_POINT
    check_memory(estimate, f"grid {n1} x {n2} x {na} ({lines} lines, chunks of {chunk} points)", error)
    if lines * na > MAX_GRID_POINTS:
        raise error(f"grid {n1} x {n2} x {na} has {lines * na:.3g} points; allowed up to {float(MAX_GRID_POINTS):.3g}")


def check_resolved(alpha_deg, span_deg, tol_deg: float, error: type = ValueError, prefix: str = "") -> None:
    """Refuse a task that a workspace does not resolve: fewer than 2 equilibria within ``tol_deg`` of
    the task's α span, or equilibria there spanning less than ``MIN_MOVE_DEG``.

    Args:
        alpha_deg: the workspace's equilibrium angles [deg].
        span_deg: the task's smallest and largest α [deg].
        tol_deg: how far outside the span an equilibrium may lie [deg].
        prefix: put before the message (e.g. ``"task 3: "``).
    """
    import numpy as np

    lo, hi = span_deg
    a = np.asarray(alpha_deg, float)
    a = a[(a >= lo - tol_deg) & (a <= hi + tol_deg)]
    spread = float(a.max() - a.min()) if a.size else 0.0
    if a.size < 2 or spread < MIN_MOVE_DEG:
        raise error(f"{prefix}the workspace holds {a.size} equilibri{'um' if a.size == 1 else 'a'} within {tol_deg:g} "
                    f"deg of the task's alpha range {lo:.3f} .. {hi:.3f} deg (spanning {spread:.3f} deg); a plan "
                    f"needs at least 2 spanning >= {MIN_MOVE_DEG:g} deg: compute the workspace on a finer grid")
