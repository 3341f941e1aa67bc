"""A small progress bar on stderr (no extra dependency)."""

from __future__ import annotations

import sys
import time


class Progress:
    """Progress over ``total`` units of work.

    On a terminal it redraws one line; otherwise it prints a line at every
    10 % so that logs stay short. ``quiet=True`` prints nothing.
    """

    def __init__(self, total: float, label: str, unit: str = "", quiet: bool = False, stream=None):
        self.total = max(float(total), 1e-300)
        self.label, self.unit, self.quiet = label, unit, quiet
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.done = 0.0
        self.t0 = time.perf_counter()
        self._last_decile = -1
        self._last_draw = 0.0

    def update(self, amount: float = 1.0, note: str = "") -> None:
        self.done += amount
        if self.quiet:
            return
        frac = min(self.done / self.total, 1.0)
        now = time.perf_counter()
        decile = int(frac * 10)
        if self.tty:
            if now - self._last_draw < 0.1 and frac < 1.0:
                return
        elif decile == self._last_decile and frac < 1.0:
            return
        self._last_draw, self._last_decile = now, decile
        elapsed = now - self.t0
        rate = self.done / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        line = f"{self.label} [{bar}] {100 * frac:5.1f}%  {_si(rate)}{self.unit}/s  ETA {eta:5.0f}s {note}"
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if not self.quiet and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _si(x: float) -> str:
    for div, prefix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= div:
            return f"{x / div:6.2f} {prefix}"
    return f"{x:6.2f} "
