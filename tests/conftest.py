"""Shared fixtures. float64 is on as soon as dejax is imported.

The test session shares one persistent XLA compilation cache (a fresh temporary
directory, made by the pytest-xdist controller and handed to its workers through
DEJAX_TEST_XLA_CACHE, and to the CLI subprocesses through JAX_COMPILATION_CACHE_DIR),
so a function compiled by one test, worker or subprocess is not compiled again by the
next: this keeps CI within its time budget. It keeps every program, as ``dejax.cli``
does (no minimum compile time), and never outlives the session.
"""

import atexit
import os
import shutil
import tempfile

if "DEJAX_TEST_XLA_CACHE" in os.environ:  # a pytest-xdist worker: the controller's cache
    _CACHE = os.environ["DEJAX_TEST_XLA_CACHE"]
else:
    _CACHE = os.environ["DEJAX_TEST_XLA_CACHE"] = tempfile.mkdtemp(prefix="dejax-test-xla-cache-")
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # the small programs too (dejax.cli does the same)

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import dejax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


@pytest.fixture(scope="session")
def params():
    return dejax.Params()


@pytest.fixture(scope="session")
def paper_workspace(params):
    """Algorithm 1 on the paper's 200 × 200 × 400 grid (16 M points), computed once per test process."""
    return dejax.compute_workspace(params, dejax.Grid(200, 200, 400))


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(20261215)


def random_q(rng, n):
    """Random configurations inside the working range (well inside Q)."""
    qx = rng.uniform(-0.016, 0.016, n)
    qy = rng.uniform(0.034, 0.041, n)
    al = rng.uniform(-0.45, 0.45, n)
    return np.stack([qx, qy, al], axis=-1)


def stand_in_result(parametrization, ok, wall_time_s=0.0, iterations=0):
    """A ``planning.TaskResult`` with no plan behind it, for routing tests: feasible, tracked (error 0)
    and with the closed-loop input in U if ``ok``, else infeasible with a tracking error of 1."""
    from dejax import planning

    rep = planning.Feasibility(np.bool_(ok), 0.0, 0.0, 0.0, 0.0, np.bool_(False))
    return planning.TaskResult(None, rep, None, iterations, wall_time_s, parametrization, None, None,
                               0.0 if ok else 1.0, 0.0, ok)
