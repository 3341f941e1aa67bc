"""One cache for built programs (jitted, vmapped functions), bounded in size."""

from __future__ import annotations

import collections
import threading
from typing import Any, Callable, Hashable


class Programs:
    """Built programs keyed by their static settings; the least recently used is dropped past ``maxsize``.

    A jitted function keeps its compiled executables alive, so an unbounded cache grows with every
    new parameter set, configuration or step count a long-running process plans with. Dropping one only
    costs a rebuild (and a compile, unless the persistent cache holds it).

    Safe to share between threads (``dejax reproduce`` plans its cases on several): ``get`` holds a
    lock, so ``build`` should only construct the program (a ``jax.jit`` or an ``exported`` wrapper,
    which trace and compile on their first call), not run it.

    Args:
        maxsize: most programs kept.
    """

    def __init__(self, maxsize: int = 16):
        self.maxsize = maxsize
        self._items: collections.OrderedDict[Hashable, Any] = collections.OrderedDict()
        self._lock = threading.RLock()

    def get(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """The program for ``key``, built by ``build()`` on first use."""
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
            value = self._items[key] = build()
            while len(self._items) > self.maxsize:
                self._items.popitem(last=False)
            return value

    def __len__(self) -> int:
        return len(self._items)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()
