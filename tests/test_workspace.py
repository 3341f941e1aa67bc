"""Algorithm 1: residuals, completeness against SciPy brentq, stability, scale features."""

import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import jax
import jax.numpy as jnp
from scipy.optimize import brentq

from dejax import io, model, workspace
from reference import sympy_gz_functions

SMALL = workspace.Grid(n1=30, n2=30, na=100)


@pytest.fixture(scope="module")
def small_ws(tmp_path_factory, params):
    path = tmp_path_factory.mktemp("ws") / "small.h5"
    counts = io.stream_workspace(path, params, SMALL, quiet=True)
    return path, counts, io.read_workspace(path)


def test_every_equilibrium_has_tiny_residual(small_ws, params):
    # ‖G − Jᵀu‖ recomputed with the model, moment row divided by a to make it
    # a force, ≤ 1e-9 of the DEA force scale Σ|A0 W'(λ_i)|; and u ∈ U.
    _, _, ws = small_ws
    assert len(ws["q"]) > 10

    @jax.jit
    @jax.vmap
    def residual(q, u):
        r = model.generalized_force(params, q) - model.actuation_jacobian(params, q).T @ u
        return jnp.linalg.norm(r / jnp.array([1.0, 1.0, params.a])) / model.force_scale(params, q)

    res = np.asarray(residual(ws["q"], ws["u"]))
    assert res.max() < 1e-9
    assert (ws["u"] >= 0).all() and (ws["u"] <= params.u_max).all()
    np.testing.assert_allclose(ws["voltage"], np.sqrt(ws["u"] / params.gamma), rtol=1e-12)


def test_completeness_against_brentq(small_ws, params):
    # Independent reference: SymPy-built Gz(z) sampled on the same grid, brentq
    # (xtol 1e-13) on every sign change, u = Gza filtered to U. Same roots to
    # 1e-9 rad, and no more; the same number of sign changes.
    _, counts, ws = small_ws
    gz, _ = sympy_gz_functions(params)
    al = SMALL.alpha_values()
    lam = SMALL.lam_values(SMALL.n1) * params.L1
    found, n_sign = [], 0
    with np.errstate(invalid="ignore"):
        for i1, l1 in enumerate(lam):
            for i2, l2 in enumerate(lam):
                g = gz(np.full_like(al, l1), np.full_like(al, l2), al)[2]
                ok = np.isfinite(g)
                s = np.sign(g)
                idx = np.nonzero(ok[:-1] & ok[1:] & ((s[:-1] * s[1:] < 0) | (s[:-1] == 0)))[0]
                n_sign += len(idx)
                for j in idx:
                    a = brentq(lambda x: gz(l1, l2, x)[2], al[j], al[j + 1], xtol=1e-13, rtol=1e-15)
                    u = gz(l1, l2, a)[:2]
                    if np.all((u >= 0) & (u <= params.u_max)):
                        found.append((l1, l2, a))
    found = np.array(sorted(found))
    assert n_sign == counts["sign_changes"]
    ours = np.array(sorted(map(tuple, ws["z"])))
    assert ours.shape == found.shape
    np.testing.assert_allclose(ours[:, :2], found[:, :2], rtol=1e-14)
    assert np.abs(ours[:, 2] - found[:, 2]).max() < 1e-9


def test_stability_flags_match_finite_difference_hessian(small_ws, params):
    # K by central differences (h = 1e-7) of G − Jᵀu, eigvalsh in NumPy.
    _, _, ws = small_ws
    res = jax.jit(lambda q, u: model.generalized_force(params, q) - model.actuation_jacobian(params, q).T @ u)
    h = 1e-7
    for q, u, stable, eig in zip(ws["q"], ws["u"], ws["stable"], ws["stiffness_eigenvalues"]):
        K = np.stack([(np.asarray(res(q + h * e, u)) - np.asarray(res(q - h * e, u))) / (2 * h) for e in np.eye(3)], 1)
        ev = np.linalg.eigvalsh(0.5 * (K + K.T))
        np.testing.assert_allclose(eig, ev, rtol=1e-5, atol=1e-6 * np.abs(ev).max())
        assert bool(stable) == bool(ev.min() > 0)


def test_file_layout_and_counts(small_ws, params):
    path, counts, ws = small_ws
    with h5py.File(path, "r") as f:
        for name, shape in [("q", 3), ("z", 3), ("u", 2), ("voltage", 2), ("stiffness_eigenvalues", 3)]:
            assert f["equilibria"][name].shape[1:] == (shape,)
            assert f["equilibria"][name].dtype == np.float64
        assert f["equilibria"]["stable"].dtype == bool
        assert json.loads(f.attrs["params"]) == params.to_dict()
        assert json.loads(f.attrs["grid"])["na"] == SMALL.na
        for key in ("dejax_version", "created", "counts"):
            assert key in f.attrs
        assert "progress" not in f.attrs
    c = ws.counts
    assert c["evaluated"] == SMALL.points
    assert c["sign_changes"] == c["roots_outside_q"] + c["unconverged"] + c["infeasible"] + c["feasible"]
    assert c["unconverged"] == 0
    assert c["feasible"] == len(ws["q"])


def _same_file(a, b, skip=("created",)):
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        assert {k: v for k, v in fa.attrs.items() if k not in skip} == \
               {k: v for k, v in fb.attrs.items() if k not in skip}
        for name in io.EQUILIBRIA_FIELDS:
            np.testing.assert_array_equal(fa["equilibria"][name][()], fb["equilibria"][name][()])


def test_resume_gives_the_same_file(tmp_path, params):
    grid = workspace.Grid(24, 24, 80)
    full = tmp_path / "full.h5"
    io.stream_workspace(full, params, grid, levels=1, chunk_points=8000, quiet=True)
    part = tmp_path / "part.h5"
    c = io.stream_workspace(part, params, grid, levels=1, chunk_points=8000, quiet=True, stop_after_chunks=3)
    assert not c["complete"] and not part.exists() and io.partial_path(part).exists()
    c = io.stream_workspace(part, params, grid, levels=1, chunk_points=8000, quiet=True, resume=True, stop_after_chunks=4)  # stops inside level 1
    assert not c["complete"]
    c = io.stream_workspace(part, params, grid, levels=1, chunk_points=8000, quiet=True, resume=True)
    assert c["complete"] and part.exists() and not io.partial_path(part).exists()
    _same_file(full, part)


def test_resume_refuses_other_settings(tmp_path, params):
    out = tmp_path / "w.h5"
    io.stream_workspace(out, params, workspace.Grid(10, 10, 20), chunk_points=400, quiet=True, stop_after_chunks=1)
    with pytest.raises(workspace.WorkspaceError, match="other settings"):
        io.stream_workspace(out, params, workspace.Grid(10, 10, 21), resume=True, quiet=True)


def test_shards_merge_to_the_single_run(tmp_path, params):
    grid = workspace.Grid(20, 20, 60)
    single = tmp_path / "single.h5"
    io.stream_workspace(single, params, grid, chunk_points=3000, quiet=True)
    shards = []
    for i in range(3):
        s = tmp_path / f"s{i}.h5"
        io.stream_workspace(s, params, grid, shard=(i, 3), chunk_points=3000, quiet=True)
        shards.append(s)
    merged = tmp_path / "merged.h5"
    io.merge_workspaces(shards, merged)
    _same_file(single, merged)
    with pytest.raises(workspace.WorkspaceError, match="cover"):
        io.merge_workspaces(shards[:2], tmp_path / "bad.h5")


def test_four_host_devices_give_the_identical_file(tmp_path, small_ws):
    # Chunks sharded over 4 XLA host devices (subprocess, so the flag applies
    # before JAX starts) give the same file as one device, bit for bit.
    path, _, _ = small_ws
    out = tmp_path / "four.h5"
    code = ("import jax, dejax; from dejax import io, workspace as w; assert len(jax.devices()) == 4; "
            f"io.stream_workspace({str(out)!r}, dejax.Params(), w.Grid(30, 30, 100), quiet=True)")
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    _same_file(path, out)


def test_refinement_finds_more_feasible_points_per_evaluation(tmp_path, params, small_ws):
    _, counts, _ = small_ws
    out = tmp_path / "ref.h5"
    c = io.stream_workspace(out, params, SMALL, levels=2, quiet=True)
    uniform = counts["feasible"] / counts["evaluated"]
    refined = c["feasible"] / c["evaluated"]
    assert c["feasible"] > 3 * counts["feasible"]
    assert refined > 2 * uniform
    ws = io.read_workspace(out)
    assert set(np.unique(ws["level"])) == {0, 1, 2}


def test_paper_grid_reproduces_design_figures(paper_workspace):
    # The default robot on 200 × 200 × 400: ≈ 505 feasible (±5 %), α spans ≈ ±24.95°,
    # ≈ 426 stable and 79 unstable, every point with |α| ≥ 5° stable.
    ws = paper_workspace
    c = ws.counts
    n = len(ws["q"])
    assert abs(n - 505) <= 0.05 * 505
    deg = np.degrees(ws["q"][:, 2])
    assert deg.min() == pytest.approx(-24.95, abs=0.1) and deg.max() == pytest.approx(24.95, abs=0.1)
    st = ws["stable"]
    assert abs(st.sum() - 426) <= 0.05 * 426 and abs((~st).sum() - 79) <= 0.1 * 79
    assert st[np.abs(deg) >= 5].all()
    assert c["sign_changes"] == pytest.approx(60742, rel=0.01)
