"""A shipped library of solved crossings: first guesses for the input-space planner.

The input plan θ of a rest-to-rest move (the bump coefficients of ``inputs``, relative to the
logit of the static blend) changes smoothly with the end poses and the duration, and that of a
sine with its amplitude and centre, so a solved neighbour is a far better first guess than
``initial_theta``: Levenberg–Marquardt from it needs a fraction of the steps, and starts inside
the basin the cold start has to find first.

The entries live in ``crossings.json`` beside this module, written by
``scripts/build_crossing_library.py``; each is a verified plan of the default robot. The robot
is mirror-symmetric (``qx → −qx``, ``α → −α`` with the two DEAs swapped leaves eq. (1)
unchanged), so an entry from α_a to α_b also serves the move from −α_a to −α_b, with θ's rows
swapped, and a sine entry ``c + a·sin(2πft)`` the sine ``−c − a·sin(2πft)``. A guess is only a
start: the planner's result is judged as any other.
"""

from __future__ import annotations

import functools
import json
import math
import os
import pathlib
import tempfile
from typing import NamedTuple

import numpy as np

from ._optimise import RESTART_W_END, SINE_RESTART_U_FRAC
from ._parametrization import REST_TO_REST, InputSpaceConfig, Task

LIBRARY_FILE = pathlib.Path(__file__).with_name("crossings.json")
"""The shipped library."""

MAX_DISTANCE_DEG = 12.0
"""The farthest entry used as a guess: ``|Δα_start| + |Δα_end|`` [deg]."""

DURATION_RATIO = 1.5
"""Entries are used for durations within this ratio of their own (either way)."""

LIBRARY_ITER = 150
"""Levenberg–Marquardt steps of the try from a library guess, before the cold chain."""

BASIN_DROP = 100.0
"""A failed rest-to-rest try from a library guess whose loss fell by at least this factor (its lowest
over its first) has found the solution's basin and is continued (``CONTINUE_ITER``) before the cold
chain: through the unstable snap the valley is long and narrow, and how many steps LM needs along it
depends on round-off (the loss's RK4 step, the summation order)."""

BASIN_CHECK = 50
"""A rest-to-rest try from a library guess is checked against ``BASIN_DROP`` every this many steps; one
that has found the basin is continued (``continuation_config``) at once, not after all its steps."""

SINE_CHECK = 10
"""A sine's try from a library guess runs in chunks of this many Levenberg–Marquardt steps (``SINE_GAIN``)."""

SINE_GAIN = 0.1
"""A sine's try from a library guess ends after a chunk (``SINE_CHECK``) that brought its closest max
``|α − α_ref|`` less than this fraction nearer the sine, once that is within ``SINE_PLAN_SHARE`` of the
tolerance: near a solved entry the steps toward ``track_stop`` then buy a few thousandths of a degree
each, at the cost of a rollout and a Jacobian."""


CONTINUE_ITER = 300
"""Levenberg–Marquardt steps of the continuation of a try that found the basin (``BASIN_DROP``)."""

LIBRARY_STEP_FACTOR = 2.0
"""A try from a library entry (its continuation and pose continuation included) integrates the loss
at this multiple of the task's loss step ``cfg.dt``, but not above ``LIBRARY_STEP_MAX``
(``library_step``): from a guess in the basin, Levenberg–Marquardt needs no finer rollout than the
one whose final state matches the fine-step plan's (Fig. 4 at 1e-3 s: q to 1e-10, q̇ to 3e-9), and
each step costs half as much. The
plan is checked at the fine step as always. The cold chain keeps ``cfg.dt``: from the first guess
its path is more sensitive to the step (``docs/benchmarks.md``)."""

LIBRARY_STEP_MAX = 1e-3
"""The coarsest loss step [s] of a try from a library entry: the model's fastest linear mode
(|λ| ≤ 890 1/s at 400 of the workspace's equilibria) keeps ``|λ| dt`` below 0.9, well inside RK4's
stability region."""


def continuation_config(cfg: InputSpaceConfig) -> InputSpaceConfig:
    """The settings of the continuation of a try from a library guess (``BASIN_DROP``): the try's own,
    ``CONTINUE_ITER`` steps, with the terminal term at least ``RESTART_W_END`` (it aims at the
    arrival test itself, as the restart chain's second try does)."""
    return cfg._replace(max_iter=CONTINUE_ITER, w_end=max(cfg.w_end, RESTART_W_END))


def in_basin(loss: np.ndarray) -> bool:
    """A try's loss history (every evaluated iterate, the first at the guess) fell by ``BASIN_DROP``."""
    loss = np.asarray(loss, float)
    finite = loss[np.isfinite(loss)]
    return bool(loss.size > 1 and np.isfinite(loss[0]) and finite.size
                and finite.min() * BASIN_DROP <= loss[0])


MAX_SINE_DISTANCE_DEG = 4.0
"""The farthest sine entry used as a guess: ``|Δamplitude| + |Δcentre|`` [deg]."""

SINE_RATIO = 1.1
"""Sine entries are used for frequencies and durations within this ratio of their own (either way):
θ lives in normalised time, so a sine of another period or length is another input profile."""


class Crossing(NamedTuple):
    """One solved move: rest to rest, or a sine (``sine`` set).

    Attributes:
        q_start, q_end: its end equilibria, f64[3] [m, m, rad] (a sine: its start pose, twice).
        duration: T [s].
        config: the ``InputSpaceConfig`` it was solved with (``theta``'s basis and cap).
        theta: the solved coefficients, f64[2, K].
        sine: a sine's ``(amplitude [rad], frequency [Hz], centre [rad])``; None rest to rest.
    """

    q_start: np.ndarray
    q_end: np.ndarray
    duration: float
    config: InputSpaceConfig
    theta: np.ndarray
    sine: tuple | None = None

    @property
    def alpha_start(self) -> float:
        """α at the start [rad]."""
        return float(self.q_start[2])

    @property
    def alpha_end(self) -> float:
        """α at the end [rad]."""
        return float(self.q_end[2])


def _config_of(d: dict) -> InputSpaceConfig:
    return InputSpaceConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


def read_library(path: str | os.PathLike = LIBRARY_FILE) -> tuple[Crossing, ...]:
    """The entries of a library file (none if it does not exist).

    Raises:
        ValueError: for a file that is not a library (names the file).
    """
    path = pathlib.Path(path)
    if not path.exists():
        return ()
    try:
        rows = json.loads(path.read_text())["crossings"]
        return tuple(Crossing(np.asarray(r["q_start"], float), np.asarray(r["q_end"], float), float(r["duration"]),
                              _config_of(r["config"]), np.asarray(r["theta"], float),
                              None if r.get("sine") is None else tuple(float(v) for v in r["sine"])) for r in rows)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path} is not a crossing library: {exc}") from None


@functools.lru_cache(maxsize=1)
def shipped() -> tuple[Crossing, ...]:
    """The shipped library's entries (read once per process)."""
    return read_library(LIBRARY_FILE)


def write_library(path: str | os.PathLike, entries: tuple[Crossing, ...] | list[Crossing]) -> None:
    """Write entries to a library file (to a temporary name, then moved into place)."""
    path = pathlib.Path(path)
    rows = [{"q_start": np.asarray(e.q_start).tolist(), "q_end": np.asarray(e.q_end).tolist(), "duration": e.duration,
             "config": e.config._asdict(), "theta": np.asarray(e.theta).tolist(),
             **({} if e.sine is None else {"sine": [float(v) for v in e.sine]})} for e in entries]
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump({"crossings": rows}, f, indent=1)
    os.replace(tmp, path)


def nearest(task: Task, entries: tuple[Crossing, ...]) -> tuple[Crossing, bool, float] | None:
    """The entry nearest a task, directly or mirrored.

    Returns:
        ``(entry, mirrored, distance [deg])``. Rest to rest: the entry (or its mirror image) of a
        rest-to-rest move of a duration within ``DURATION_RATIO`` whose ``|Δα_start| + |Δα_end|``
        is smallest, if that is at most ``MAX_DISTANCE_DEG`` (ties: the nearer duration). A sine:
        the sine entry (or its mirror image) of a frequency and a duration within ``SINE_RATIO``
        whose ``|Δamplitude| + |Δcentre|`` is smallest, if that is at most
        ``MAX_SINE_DISTANCE_DEG``. None otherwise.
    """
    if not entries:
        return None
    T = float(task.duration)
    if int(task.kind) == REST_TO_REST:
        want, limit = (math.degrees(float(task.q_start[2])), math.degrees(float(task.q_end[2]))), MAX_DISTANCE_DEG
    else:
        want, limit = (math.degrees(float(task.amp)), math.degrees(float(task.center))), MAX_SINE_DISTANCE_DEG
    best = None
    for e in entries:
        if (e.sine is None) != (int(task.kind) == REST_TO_REST):
            continue
        r_T = abs(math.log(T / e.duration))
        if e.sine is None:
            ratio, bound = r_T, r_T <= math.log(DURATION_RATIO) + 1e-12
            have = (math.degrees(e.alpha_start), math.degrees(e.alpha_end))
        else:
            r_f = abs(math.log(float(task.freq) / e.sine[1]))
            ratio, bound = r_T + r_f, max(r_T, r_f) <= math.log(SINE_RATIO) + 1e-12
            have = (math.degrees(e.sine[0]), math.degrees(e.sine[2]))
        if not bound:
            continue
        for mirrored, (sa, sb) in ((False, have), (True, (-have[0], -have[1]))):
            d = abs(want[0] - sa) + abs(want[1] - sb)
            key = (d, ratio)
            if d <= limit and (best is None or key < best[0]):
                best = (key, e, mirrored)
    return None if best is None else (best[1], best[2], best[0][0])


class Guess(NamedTuple):
    """A first guess from the library (``warm_start``).

    Attributes:
        theta: the entry's coefficients (rows swapped if mirrored), f64[2, K] in ``config``'s basis.
        config: the settings of the try from it (``library_config``).
        entry: the entry it comes from.
        mirrored: the entry's mirror image was used.
        distance_deg: ``|Δα_start| + |Δα_end|`` between the task and the (mirrored) entry [deg].
    """

    theta: np.ndarray
    config: InputSpaceConfig
    entry: Crossing
    mirrored: bool
    distance_deg: float

    @property
    def label(self) -> str:
        """One line naming the entry, e.g. ``library: alpha -24.27 -> +24.27 deg T=2 s (mirrored), 0.50 deg away``
        or ``library: sine +24.00 deg 0.5 Hz about +0.00 deg T=2 s, 0.00 deg away``."""
        s, e = (-1.0 if self.mirrored else 1.0), self.entry

        def deg(x):  # signed, with no "-0.00" for a mirrored 0
            return f"{s * math.degrees(x) + 0.0:+.2f}"

        what = (f"alpha {deg(e.alpha_start)} -> {deg(e.alpha_end)} deg" if e.sine is None else
                f"sine {deg(e.sine[0])} deg {e.sine[1]:g} Hz about {deg(e.sine[2])} deg")
        return (f"library: {what} T={e.duration:g} s{' (mirrored)' if self.mirrored else ''}, "
                f"{self.distance_deg:.2f} deg away")


def library_config(cfg: InputSpaceConfig, entry: Crossing) -> InputSpaceConfig:
    """The settings of the try from a library entry: ``cfg`` (the task's own: its cap, tolerances) with
    the entry's basis and terminal weight, so that its θ is used as it was solved, the loss step
    ``library_step(cfg.dt)``, and Levenberg–Marquardt from the start for ``LIBRARY_ITER`` steps (the
    guess is already in the basin Adam would look for), no restarts. A sine entry is tried at its own cap (θ is relative to the
    cap, so another cap is another input profile) where that is at most ``cfg``'s, or above it up to
    ``SINE_RESTART_U_FRAC`` if ``cfg.restarts`` (the cap the restart chain would go to:
    ``restarts``); else at ``cfg``'s."""
    cap, own = cfg.u_frac, entry.config.u_frac
    if entry.sine is not None and (own <= cap or (cfg.restarts and own <= SINE_RESTART_U_FRAC)):
        cap = own
    return cfg._replace(basis=entry.config.basis, w_end=entry.config.w_end, u_frac=cap, adam_iter=0,
                        max_iter=LIBRARY_ITER, restarts=False, dt=library_step(cfg.dt))


def library_step(dt: float) -> float:
    """The loss step [s] of a try from a library entry for a task whose loss step is ``dt`` [s]:
    ``LIBRARY_STEP_FACTOR · dt``, at most ``LIBRARY_STEP_MAX`` (and never below ``dt``)."""
    return max(dt, min(LIBRARY_STEP_FACTOR * dt, LIBRARY_STEP_MAX))


def warm_start(task: Task, cfg: InputSpaceConfig, entries: tuple[Crossing, ...] | None = None) -> Guess | None:
    """The first guess from the library for a task and the settings to try it with; None if no entry is
    near (``nearest``).

    Args:
        task: the task.
        cfg: the task's settings (``library_config`` keeps all but the basis, the terminal weight
            and the loop's).
        entries: the library; default the shipped one (``shipped``).
    """
    hit = nearest(task, shipped() if entries is None else entries)
    if hit is None:
        return None
    e, mirrored, distance = hit
    theta = np.array(np.asarray(e.theta)[::-1] if mirrored else e.theta)
    return Guess(theta, library_config(cfg, e), e, mirrored, distance)
