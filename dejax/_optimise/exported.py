"""Programs kept between runs as exported StableHLO (``jax.export``), so that a warm run does not trace them.

The persistent XLA cache (``dejax._cache``) keeps compiled code, but every process still traces
and lowers each jitted function before it can look the code up. An ``ExportedFunction`` traces
once per signature (across processes, not once per process), exports the program
(``jax.export.export``) and stores it in ``<cache folder>/exported/<version>`` (``folder``);
later processes load it and call it (``Exported.call``) without tracing the Python function.

An entry's file name is a hash of its key:

* the function's name and its static configuration (``static``: every value the function closes
  over that is not an argument, e.g. parameters baked in as constants, settings, step counts);
* the signature of the arguments: the pytree structure and each leaf's shape, dtype and weak type;
* the hash of every ``dejax`` source file, the JAX and jaxlib versions, the backend and the JAX
  settings that change how a function is traced (64-bit mode, default matmul precision).

So a changed source file, a new JAX or another configuration never loads an old program. Each
file also stores its full key and a checksum of its payload: an entry that does not match (a
hash collision, a truncated or corrupt file) is ignored and rebuilt. Files are written to a
temporary name and moved into place with ``os.replace``, so processes that write the same entry
at once leave one whole file.

The programs are loaded with ``pickle`` from the user's own cache folder (the trust placed in the
XLA cache beside it). A program that cannot be exported, or a cache that is off or not writable,
falls back to plain ``jax.jit``: the result is the same, only slower to start.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import os
import pathlib
import pickle
import shutil
import tempfile
import threading
import warnings
from collections.abc import Callable
from typing import Any

import jax

MAGIC = b"dejax-exported-1\n"
"""First bytes of every entry file (its format version)."""

ENV_SWITCH = "DEJAX_EXPORT_CACHE"
"""Environment variable: ``0`` switches the exported-program cache off (programs are traced every run)."""


def tree_hash(root: str | os.PathLike) -> str:
    """SHA-256 (hex) over the relative path and bytes of every ``.py`` file under ``root``."""
    root = pathlib.Path(root)
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(b"\0")
        h.update(path.read_bytes())
        h.update(b"\0")
    return h.hexdigest()


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """``tree_hash`` of the ``dejax`` package (computed once per process)."""
    return tree_hash(pathlib.Path(__file__).resolve().parents[1])


def _environment() -> str:
    import jaxlib

    c = jax.config
    return (f"jax {jax.__version__} jaxlib {jaxlib.__version__} backend {jax.default_backend()} "
            f"x64 {c.jax_enable_x64} matmul {c.jax_default_matmul_precision} "
            f"prng {c.jax_default_prng_impl} partitionable {c.jax_threefry_partitionable}")


def folder() -> str | None:
    """The folder of the exported programs of this source and JAX, or None when off.

    ``exported/<version>`` inside the XLA cache folder (``dejax._cache.enable_cache``), one
    ``<version>`` per source hash and JAX environment; creating a new one removes all but the
    ``KEEP_VERSIONS`` most recently used others. None when the XLA cache is off or not writable,
    or when ``$DEJAX_EXPORT_CACHE`` is ``0``.
    """
    if os.environ.get(ENV_SWITCH, "1").strip() == "0":
        return None
    from .._cache import enable_cache

    base = enable_cache()
    if base is None:
        return None
    root = os.path.join(base, "exported")
    version = hashlib.sha256(f"{source_hash()} {_environment()}".encode()).hexdigest()[:16]
    path = os.path.join(root, version)
    try:
        if not os.path.isdir(path):
            os.makedirs(path, exist_ok=True)
            _prune(root, keep=path)
        else:
            os.utime(path)  # most recently used
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None


KEEP_VERSIONS = 4
"""Folders of other source versions kept beside the current one (older ones are removed)."""


def _prune(root: str, keep: str) -> None:
    """Remove all but the ``KEEP_VERSIONS`` most recently used version folders under ``root`` besides ``keep``."""
    try:
        others = [e.path for e in os.scandir(root) if e.is_dir() and e.path != keep]
        others.sort(key=os.path.getmtime, reverse=True)
    except OSError:
        return
    for old in others[KEEP_VERSIONS:]:
        shutil.rmtree(old, ignore_errors=True)  # another process may be removing it too


def signature(args: tuple) -> tuple:
    """``(treedef, ((shape, dtype, weak_type), ...))`` of a call's arguments (hashable)."""
    leaves, tree = jax.tree_util.tree_flatten(args)
    avals = []
    for leaf in leaves:
        t = jax.typeof(leaf)
        avals.append((tuple(t.shape), str(t.dtype), bool(getattr(t, "weak_type", False))))
    return tree, tuple(avals)


def entry_key(name: str, static: Any, sig: tuple) -> str:
    """The full text key of one entry (``signature``'s treedef is written with ``str``)."""
    tree, avals = sig
    return "\n".join([f"name {name}", f"static {static!r}", f"tree {tree}", f"avals {avals!r}",
                      f"source {source_hash()}", _environment()])


def _file_of(base: str, name: str, key: str) -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)[:60]
    return os.path.join(base, f"{safe}-{hashlib.sha256(key.encode()).hexdigest()[:40]}.exp")


def _encode(exp, key: str) -> bytes:
    fields = {f.name: getattr(exp, f.name) for f in dataclasses.fields(exp) if f.name != "_get_vjp"}
    payload = pickle.dumps((key, fields), protocol=pickle.HIGHEST_PROTOCOL)
    return MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload


def _decode(blob: bytes, key: str):
    """The ``jax.export.Exported`` in an entry file's bytes, or None when they are not a whole entry for ``key``."""
    if not blob.startswith(MAGIC):
        return None
    digest, sep, payload = blob[len(MAGIC):].partition(b"\n")
    if not sep or hashlib.sha256(payload).hexdigest().encode() != digest:
        return None
    stored_key, fields = pickle.loads(payload)
    if stored_key != key:
        return None
    return jax.export.Exported(**fields, _get_vjp=None)


def load(path: str, key: str):
    """The exported program stored at ``path`` for ``key``, or None (missing, stale, corrupt or unreadable)."""
    try:
        with open(path, "rb") as f:
            blob = f.read()
    except OSError:
        return None
    try:
        return _decode(blob, key)
    except Exception:  # noqa: BLE001 - a damaged entry of any kind is rebuilt, never raised
        return None


def store(path: str, exp, key: str) -> bool:
    """Write an entry atomically (a temporary file in the same folder, then ``os.replace``); False on failure."""
    try:
        blob = _encode(exp, key)
    except Exception:  # noqa: BLE001 - e.g. a pytree node that cannot be pickled: the program is not kept
        return False
    base = os.path.dirname(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=".exp", dir=base)
    except OSError:
        return False
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(blob)
        os.replace(tmp, path)
        return True
    except OSError:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        return False


MAX_SIGNATURES = 8
"""Most signatures whose loaded programs one ``ExportedFunction`` keeps in memory (least recently used dropped)."""


class ExportedFunction:
    """A jitted function whose programs are kept between runs (module docstring).

    Call it like the function. Every argument is traced (pass settings through ``static`` and a
    closure instead); each distinct signature is exported, stored and loaded once.

    Args:
        fn: the function (pure, of array pytrees).
        name: a name for the cache files (the key holds it, so two functions never share entries).
        static: every value ``fn`` depends on besides its arguments and the source (its ``repr``
            is part of the key, so it must show every number in full).
    """

    def __init__(self, fn: Callable, *, name: str, static: Any = ()):
        self.fn = fn
        self.name = name
        self.static = static
        self._jit = jax.jit(fn)
        self._calls: collections.OrderedDict = collections.OrderedDict()
        self._lock = threading.Lock()

    def __call__(self, *args):
        if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(args)):
            return self.fn(*args)  # inside another transformation: traced as part of it
        sig = signature(args)
        with self._lock:
            entry = self._calls.get(sig)
            if entry is None:
                entry = self._calls[sig] = self._build(args, sig)
                while len(self._calls) > MAX_SIGNATURES:
                    self._calls.popitem(last=False)
            else:
                self._calls.move_to_end(sig)
        call, checked = entry
        if checked:
            return call(*args)
        try:  # the first call of a program read from disk: one that does not run is rebuilt
            out = call(*args)
        except Exception:  # noqa: BLE001 - e.g. an entry that holds another signature's program
            with self._lock:
                entry = self._calls[sig] = self._build(args, sig, reuse=False)
            return entry[0](*args)
        with self._lock:
            self._calls[sig] = (call, True)
        return out

    def _build(self, args: tuple, sig: tuple, reuse: bool = True) -> tuple[Callable, bool]:
        """``(callable, checked)``: the program for ``sig``, and False when it was read from disk (not yet run)."""
        base = folder()
        if base is None:
            return self._jit, True
        key = entry_key(self.name, self.static, sig)
        path = _file_of(base, self.name, key)
        exp = load(path, key) if reuse else None
        if exp is not None:
            return jax.jit(exp.call), False
        try:
            exp = jax.export.export(self._jit)(*args)
        except Exception as exc:  # noqa: BLE001 - not exportable (e.g. a custom call outside the stable set)
            warnings.warn(f"dejax: program {self.name!r} is not kept between runs ({type(exc).__name__}: "
                          f"{exc}); it is traced every run", RuntimeWarning, stacklevel=4)
            return self._jit, True
        store(path, exp, key)
        return jax.jit(exp.call), True


def exported(fn: Callable | None = None, *, name: str, static: Any = ()):
    """``ExportedFunction(fn, name=name, static=static)``; without ``fn``, a decorator."""
    if fn is None:
        return lambda f: ExportedFunction(f, name=name, static=static)
    return ExportedFunction(fn, name=name, static=static)
