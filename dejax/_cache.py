"""The persistent XLA compilation cache: compiled programs are kept between runs."""

from __future__ import annotations

import hashlib
import os
import platform

import jax

def cache_folder() -> str | None:
    """The folder ``enable_cache`` uses, or None when the cache is switched off.

    ``$DEJAX_CACHE_DIR`` (an empty value switches the cache off), else
    ``$XDG_CACHE_HOME/dejax/xla`` or ``~/.cache/dejax/xla``, with one subfolder per machine type
    and CPU feature set, so that a home folder shared by a cluster of mixed nodes never loads code
    built for another CPU.
    """
    root = os.environ.get("DEJAX_CACHE_DIR")
    if root is None:
        root = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "dejax", "xla")
    if not root:
        return None
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln for ln in f if ln.startswith("flags")), "")
    except OSError:
        flags = ""
    tag = hashlib.sha1(f"{platform.machine()} {platform.processor()} {flags}".encode()).hexdigest()[:12]
    return os.path.join(root, f"{platform.machine()}-{tag}")


def enable_cache() -> str | None:
    """Keep compiled XLA programs between runs (idempotent).

    ``dejax.plan``, ``dejax.plan_batch``, ``dejax.compute_workspace`` and every ``dejax`` command
    call this, so the cache is on by default; set ``DEJAX_CACHE_DIR`` to an empty string to switch
    it off. A cache set through JAX's own ``JAX_COMPILATION_CACHE_DIR`` is left as it is. Every
    program is kept, however fast it compiled (``jax_persistent_cache_min_compile_time_secs`` 0,
    unless ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS`` is set): a plan is made of many small
    programs.

    The planners' exported programs (``dejax._optimise.exported``, so that a warm run does not
    trace them) are kept in the ``exported`` subfolder of the same folder.

    Returns:
        The cache folder, or None when off or not writable (then every run compiles anew).
    """
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    folder = cache_folder()
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    if not os.access(folder, os.W_OK):
        return None
    jax.config.update("jax_compilation_cache_dir", folder)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in os.environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder
