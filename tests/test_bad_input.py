"""Bad and edge inputs to every command and to the Python API (issue 28).

Each refused case asserts: exit code 2 (or the API's exception type, a ``ValueError``), one line on
stderr naming the value, no traceback, no file under the requested output name, and every input
file unchanged (hashed before and after each test). Almost every case is refused at the boundary,
before any program is compiled; the few real workspaces are tiny and built once per module.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io as _io
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dejax
from dejax import _limits, cli, io

FAST = settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True,
                database=None)


# ----------------------------------------------------------------------------------------------- helpers

def run_cli(*args) -> tuple[int, str]:
    """``dejax ARGS`` in this process: (exit code, stderr)."""
    err, out = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli.main([str(a) for a in args])
        except SystemExit as exc:  # argparse
            rc = exc.code
    return rc, err.getvalue()


def refused(rc, err, *needles, out=None):
    """Exit 2, one line on stderr holding every needle, no traceback, nothing written under ``out``."""
    lines = err.strip().splitlines()
    assert rc == 2, (rc, err)
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    if out is not None:  # an output that did not exist before the command
        assert not pathlib.Path(out).exists(), out
        assert not io.partial_path(out).exists(), io.partial_path(out)


def digest(path) -> str:
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The inputs every test reads: workspaces (whole, empty, shards, an interrupted run), params, tasks."""
    d = tmp_path_factory.mktemp("inputs")
    p = dejax.Params()
    g16 = dejax.Grid(16, 16, 32)
    f = {"dir": d}
    f["W"] = d / "W.h5"
    io.stream_workspace(f["W"], p, g16)
    f["E"] = d / "E.h5"  # no feasible equilibrium on this grid
    io.stream_workspace(f["E"], p, dejax.Grid(10, 10, 20))
    for i, n in ((0, 2), (1, 2), (1, 3)):
        f[f"S{i}{n}"] = d / f"S{i}of{n}.h5"
        io.stream_workspace(f[f"S{i}{n}"], p, g16, shard=(i, n))
    f["R"] = d / "R.h5"  # an interrupted run: only R.h5.partial exists
    io.stream_workspace(f["R"], p, g16, chunk_points=64, stop_after_chunks=1)
    f["Rp"] = io.partial_path(f["R"])
    assert f["Rp"].exists() and not f["R"].exists()
    f["P"] = d / "P.json"
    dejax.save_params(p, f["P"])
    f["Pother"] = d / "Pother.json"
    f["Pother"].write_text(json.dumps({"E_beam": 35e6}))
    f["B"] = d / "tasks.json"
    f["B"].write_text(json.dumps([dejax.Quintic(-20.0, -15.0, 0.5).to_dict()]))
    f["T"] = d / "notes.txt"
    f["T"].write_text("not a workspace\n")
    ws = dejax.load_workspace(f["W"])
    assert len(ws) > 0 and len(dejax.load_workspace(f["E"])) == 0
    f["one"] = d / "one.h5"  # a degenerate workspace: one equilibrium
    dataclasses.replace(ws, rows={k: v[:1] for k, v in ws.rows.items()}).save(f["one"])
    f["one_alpha"] = float(np.degrees(ws.q[0, 2]))
    return f


@pytest.fixture(autouse=True)
def inputs_unchanged(request):
    """No command modifies an input: every file of the module's inputs hashes the same afterwards."""
    if "files" not in request.fixturenames:
        yield
        return
    f = request.getfixturevalue("files")
    before = {p: digest(p) for p in sorted(f["dir"].iterdir()) if p.is_file()}
    yield
    after = {p: digest(p) for p in sorted(f["dir"].iterdir()) if p.is_file()}
    assert after == before


@pytest.fixture
def out(tmp_path):
    return tmp_path / "out.h5"


# ------------------------------------------------------------------------------------- dejax workspace

WORKSPACE_CASES = [
    (["--grid", "1", "10", "10"], ["n1=1", ">= 2"]),
    (["--grid", "100000", "100000", "100000"], ["100000 x 100000 x 100000", "GiB", "memory"]),
    (["--grid", "2000000", "2", "2"], ["n1=2000000", "too large"]),
    (["--grid", "1000000", "1000000", "2", "--levels", "12"], ["lattice nodes"]),
    (["--grid", "1000", "1000", "1000001"], ["na=1000001"]),
    (["--grid", "10", "10", "1e3"], ["invalid int value: '1e3'"]),
    (["--grid", "10", "10", "-5"], ["na=-5"]),
    (["--stretch", "1.0", "1.5"], ["1.0", "must be > 1"]),
    (["--stretch", "1.1", "inf"], ["lam_hi=inf", "finite"]),
    (["--stretch", "nan", "1.5"], ["lam_lo=nan", "finite"]),
    (["--stretch", "1.1", "100"], ["100", "stretch upper bound"]),
    (["--stretch", "1.6", "1.2"], ["inverted"]),
    (["--alpha", "-inf", "25"], ["alpha_lo_deg=-inf"]),
    (["--alpha", "-25", "nan"], ["alpha_hi_deg=nan"]),
    (["--alpha", "-95", "25"], ["-95", "(-90, 90)"]),
    (["--alpha", "-1e400", "25"], ["alpha_lo_deg=-inf"]),
    (["--shard", "-1/4"], ["shard -1/4"]),
    (["--shard", "1/0"], ["shard 1/0"]),
    (["--shard", "3/2"], ["shard 3/2"]),
    (["--shard", "a/b"], ["'a/b'"]),
    (["--shard", "0/2", "--levels", "1"], ["refinement levels cannot be combined with a shard"]),
    (["--levels", "-1"], ["levels=-1"]),
    (["--levels", "13"], ["levels=13"]),
    (["--chunk-points", "0"], ["chunk_points=0"]),
]


@pytest.mark.parametrize("extra, needles", WORKSPACE_CASES, ids=[" ".join(c[0]) for c in WORKSPACE_CASES])
def test_workspace_bad_settings(out, extra, needles):
    rc, err = run_cli("workspace", "--out", out, "--grid", "10", "10", "20", *extra, "--quiet")
    refused(rc, err, *needles, out=out)


def test_workspace_bad_outputs(tmp_path, files):
    # '' is named as '' (not '.'); a directory, a device, a missing folder, a non-regular partial name
    rc, err = run_cli("workspace", "--out", "", "--grid", "10", "10", "20", "--quiet")
    refused(rc, err, "''", "empty")
    rc, err = run_cli("workspace", "--out", tmp_path, "--grid", "10", "10", "20", "--quiet")
    refused(rc, err, str(tmp_path), "is a directory")
    rc, err = run_cli("workspace", "--out", tmp_path / "missing" / "w.h5", "--grid", "10", "10", "20", "--quiet")
    refused(rc, err, "does not exist", out=tmp_path / "missing" / "w.h5")
    blocked = tmp_path / "b.h5"
    io.partial_path(blocked).mkdir()
    rc, err = run_cli("workspace", "--out", blocked, "--grid", "10", "10", "20", "--quiet")
    refused(rc, err, "b.h5.partial", "not a regular file")
    assert not blocked.exists()


def test_workspace_out_dev_null_stays_a_device():
    assert os.path.exists("/dev/null")
    rc, err = run_cli("workspace", "--out", "/dev/null", "--grid", "10", "10", "20", "--quiet")
    refused(rc, err, "/dev/null", "not a regular file")
    import stat

    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
    assert not os.path.exists("/dev/null.partial")


def test_workspace_fifo_output_and_params_never_block(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    rc, err = run_cli("workspace", "--out", fifo, "--grid", "10", "10", "20", "--quiet")
    refused(rc, err, "pipe", "not a regular file")
    rc, err = run_cli("workspace", "--out", tmp_path / "w.h5", "--params", fifo, "--quiet")
    refused(rc, err, "pipe", "not a regular file", out=tmp_path / "w.h5")


def test_workspace_out_equals_params_is_refused(files, tmp_path):
    rc, err = run_cli("workspace", "--params", files["P"], "--grid", "10", "10", "20", "--out", files["P"],
                      "--quiet")
    refused(rc, err, "P.json", "is the input file")
    # through a symbolic link and a relative path too: compared by inode
    link = tmp_path / "link.json"
    link.symlink_to(files["P"])
    rc, err = run_cli("workspace", "--params", files["P"], "--grid", "10", "10", "20", "--out", link, "--quiet")
    refused(rc, err, "is the input file")
    assert link.is_symlink()


def test_workspace_refuses_a_partial_locked_by_a_running_job(tmp_path):
    target = tmp_path / "busy.h5"
    tmp = io.partial_path(target)
    with h5py.File(tmp, "w") as f:  # a running job holds its partial file open (HDF5 locks it)
        f["x"] = np.arange(1000)
        f.flush()
        before = digest(tmp)
        for extra in ([], ["--resume"]):
            rc, err = run_cli("workspace", "--out", target, "--grid", "10", "10", "20", *extra, "--quiet")
            refused(rc, err, "busy.h5.partial", "locked")
        assert digest(tmp) == before  # not truncated
    assert not target.exists()


PARAM_FILES = [
    ({"v_max": 1e308}, ["v_max=1e+308", "u_max=inf"]),
    ({"v_max": 1e-200}, ["v_max=1e-200", "u_max=0.0"]),
    ({"Lb": 1e200, "t_beam": 1e100}, ["Lb=1e+200", "beam_d"]),
    ({"eps_r": 1e-320}, ["eps_r=1e-320", "gamma"]),
    ({"eps_r": 1e300, "v_max": 1e10}, ["eps_r=1e+300, v_max=10000000000.0 give u_max=inf"]),
    ({"Lb": -1}, ["Lb=-1.0", "> 0"]),
    ({"g": -9.81}, ["g=-9.81", ">= 0"]),
    ({"a": 0.005}, ["a=0.005", "b=0.005", "a != b"]),
    ({"t_beam": 0.05}, ["t_beam=0.05", "smaller than Lb"]),
    ({"colour": 1}, ["unknown parameter 'colour'"]),
    ({"m": "heavy"}, ["m='heavy'", "must be a number"]),
    ({"m": True}, ["m=True", "must be a number"]),
    ([1, 2], ["must be a JSON object"]),
]


@pytest.mark.parametrize("content, needles", PARAM_FILES, ids=[json.dumps(c[0])[:30] for c in PARAM_FILES])
def test_bad_parameter_files(tmp_path, content, needles):
    pf = tmp_path / "p.json"
    pf.write_text(json.dumps(content))
    before = digest(pf)
    for cmd in (["workspace", "--grid", "10", "10", "20"],
                ["plan", "--workspace", tmp_path / "w.h5", "--quintic", "-20", "-15", "--duration", "1"]):
        o = tmp_path / "o.h5"
        rc, err = run_cli(*cmd, "--params", pf, "--out", o, "--quiet")
        refused(rc, err, *needles, out=o)
    assert digest(pf) == before


@pytest.mark.parametrize("text, needles", [
    ('{"v_max": NaN}', ["v_max=nan", "not finite"]),
    ('{"v_max": Infinity}', ["v_max=inf", "not finite"]),
    ('{"v_max": 1e400}', ["v_max=inf"]),
    ('{"v_max": 1' + "0" * 400 + "}", ["v_max=1000000000", "out of range"]),
    ('{"v_max": 1' + "0" * 5000 + "}", ["unreadable number"]),
    ('{"v_max": ', ["not valid JSON"]),
    ("[" * 100000, ["nested too deeply"]),
], ids=["nan", "inf", "1e400", "400-digit", "5000-digit", "truncated", "deep"])
def test_bad_parameter_file_text(tmp_path, text, needles):
    pf = tmp_path / "p.json"
    pf.write_text(text)
    o = tmp_path / "o.h5"
    rc, err = run_cli("workspace", "--params", pf, "--grid", "10", "10", "20", "--out", o, "--quiet")
    refused(rc, err, *needles, out=o)


def test_parameter_file_missing_binary_or_a_directory(tmp_path):
    o = tmp_path / "o.h5"
    rc, err = run_cli("workspace", "--params", tmp_path / "none.json", "--out", o, "--quiet")
    refused(rc, err, "none.json", "cannot read", out=o)
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00\x81")
    rc, err = run_cli("workspace", "--params", tmp_path / "bin.json", "--out", o, "--quiet")
    refused(rc, err, "bin.json", out=o)
    rc, err = run_cli("workspace", "--params", tmp_path, "--out", o, "--quiet")
    refused(rc, err, "not a regular file", out=o)


# ------------------------------------------------------------------------------- dejax workspace-merge

def _copy_with(src, dst, **attrs):
    shutil.copy(src, dst)
    with h5py.File(dst, "a") as f:
        for k, v in attrs.items():
            f.attrs[k] = v
    return dst


def test_merge_refuses_shards_that_do_not_partition_one_grid(files, tmp_path, out):
    S0, S1, S13 = files["S02"], files["S12"], files["S13"]
    other_grid = _copy_with(S1, tmp_path / "g.h5", grid=dejax.Grid(16, 16, 33).to_json())
    other_params = _copy_with(S1, tmp_path / "p.h5", params=dejax.Params(E_beam=35e6).to_json())
    other_levels = _copy_with(S1, tmp_path / "l.h5", refine=1)
    dup = shutil.copy(S0, tmp_path / "dup.h5")
    for shards, needles in [
        ([S0, S13], ["different shard counts [2, 3]"]),
        ([S0], ["shards present [0]", "0..1"]),
        ([S0, dup], ["shards present [0, 0]"]),
        ([S0, S0], ["given twice"]),
        ([S0, other_grid], ["g.h5", "in grid"]),
        ([S0, other_params], ["p.h5", "in params"]),
        ([S0, other_levels], ["l.h5", "in refine"]),
        ([S0, files["Rp"]], ["R.h5.partial", "unfinished run", "--resume"]),
        ([S0, tmp_path / "none.h5"], ["none.h5", "does not exist"]),
        ([S0, files["T"]], ["notes.txt", "not a workspace"]),
        ([S0, files["dir"]], ["is a directory"]),
    ]:
        rc, err = run_cli("workspace-merge", *shards, "--out", out, "--quiet")
        refused(rc, err, *needles, out=out)


def test_merge_out_equal_to_a_shard_is_refused(files):
    rc, err = run_cli("workspace-merge", files["S02"], files["S12"], "--out", files["S12"], "--quiet")
    refused(rc, err, "S1of2.h5", "is the input file")


def test_merge_of_a_whole_job_matches_the_single_run(files, out):
    rc, err = run_cli("workspace-merge", files["S02"], files["S12"], "--out", out, "--quiet")
    assert rc == 0, err
    a, b = dejax.load_workspace(out), dejax.load_workspace(files["W"])
    assert a.complete and len(a) == len(b)
    np.testing.assert_array_equal(a.q, b.q)


# ------------------------------------------------------------------------------------ dejax plot-workspace

def test_plot_workspace_bad_outputs_and_inputs(files, tmp_path):
    W = files["W"]
    for o, needles in [(tmp_path / "x.xyz", ["'xyz'", "not supported", "png", "pdf", "svg"]),
                       (W, ["'h5'", "not supported"]),
                       (tmp_path / "x.PNG.h5", ["'h5'"])]:
        rc, err = run_cli("plot-workspace", W, "--out", o)
        refused(rc, err, *needles, out=o if o != W else None)
    png_input = shutil.copy(W, tmp_path / "W.png")
    before = digest(png_input)
    rc, err = run_cli("plot-workspace", png_input, "--out", png_input)
    refused(rc, err, "W.png", "is the input file")
    assert digest(png_input) == before
    o = tmp_path / "fig.png"
    for src, needles in [(files["Rp"], ["R.h5.partial", "interrupted run", "--resume", "--grid 16 16 32"]),
                         (tmp_path / "none.h5", ["does not exist"]),
                         (files["T"], ["notes.txt", "not a readable HDF5 file"]),
                         (files["dir"], ["is a directory"])]:
        rc, err = run_cli("plot-workspace", src, "--out", o)
        refused(rc, err, *needles, out=o)


def test_plot_workspace_names_the_file_written(files, tmp_path):
    # no extension: matplotlib writes NAME.png, and the message says so; an empty workspace plots
    o = tmp_path / "fig"
    err, std = _io.StringIO(), _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
        rc = cli.main(["plot-workspace", str(files["E"]), "--out", str(o)])
    assert rc == 0, err.getvalue()
    assert (tmp_path / "fig.png").is_file() and not o.exists()
    assert std.getvalue().strip() == f"wrote {tmp_path / 'fig.png'}"
    assert not list(tmp_path.glob("*.partial"))


# --------------------------------------------------------------------------------------------- dejax plan

PLAN_TASK_CASES = [
    (["--quintic", "-20", "-15", "--duration", "inf"], ["duration_s=inf", "finite"]),
    (["--quintic", "-20", "-15", "--duration", "nan"], ["duration_s=nan"]),
    (["--quintic", "-20", "-15", "--duration", "0"], ["duration_s=0.0", "> 0"]),
    (["--quintic", "-20", "-15", "--duration", "-1"], ["duration_s=-1.0"]),
    (["--quintic", "-20", "-15", "--duration", "61"], ["duration_s=61.0", "out of range", "60"]),
    (["--quintic", "-20", "-15", "--duration", "1e-5"], ["duration_s=1e-05", "0.01"]),
    (["--quintic", "-20", "-15", "--duration", "1e308"], ["duration_s=1e+308"]),
    (["--quintic", "-20", "-20", "--duration", "1"], ["alpha_end_deg=-20.0", "at least 0.01 deg"]),
    (["--quintic", "-95", "0", "--duration", "1"], ["alpha_start_deg=-95.0", "out of range"]),
    (["--quintic", "-inf", "0", "--duration", "1"], ["alpha_start_deg=-inf"]),
    (["--quintic", "0", "nan", "--duration", "1"], ["alpha_end_deg=nan"]),
    (["--sine", "5", "1e6", "--duration", "1"], ["frequency_hz=1000000.0", "500 Hz", "20 samples per period"]),
    (["--sine", "5", "501", "--duration", "1"], ["frequency_hz=501.0"]),
    (["--sine", "5", "0", "--duration", "1"], ["frequency_hz=0.0", "> 0"]),
    (["--sine", "5", "-1", "--duration", "1"], ["frequency_hz=-1.0"]),
    (["--sine", "5", "inf", "--duration", "1"], ["frequency_hz=inf"]),
    (["--sine", "0", "1", "--duration", "1", "--parametrization", "paper", "--method", "random"],
     ["amplitude_deg=0.0", "too small"]),
    (["--sine", "0", "1", "--duration", "1"], ["amplitude_deg=0.0"]),
    (["--sine", "nan", "1", "--duration", "1"], ["amplitude_deg=nan"]),
    (["--sine", "1e308", "1", "--duration", "1"], ["amplitude_deg=1e+308"]),
    (["--sine", "5", "1", "--center", "89", "--duration", "1"], ["amplitude_deg=5.0", "center=89.0", "90"]),
    (["--sine", "5", "1", "--center", "-inf", "--duration", "1"], ["center=-inf"]),
    (["--sine", "5", "1", "--duration", "inf"], ["duration_s=inf"]),
    (["--quintic", "-20", "-15"], ["--duration is required"]),
    ([], ["one of --quintic, --sine or --batch is required"]),
    (["--quintic", "-20", "-15", "--duration", "1", "--max-iter", "-1"], ["max_iter=-1"]),
    (["--quintic", "-20", "-15", "--duration", "1", "--max-iter", "100000000"], ["max_iter=100000000", "10000"]),
    (["--quintic", "-20", "-15", "--duration", "1", "--seed", "-1"], ["seed=-1"]),
    (["--quintic", "-20", "-15", "--duration", "1", "--seed", str(2**40)], [f"seed={2**40}"]),
    (["--quintic", "-20", "-15", "--duration", "1", "--method", "annealing"], ["invalid choice: 'annealing'"]),
]


@pytest.mark.parametrize("extra, needles", PLAN_TASK_CASES, ids=[" ".join(c[0]) for c in PLAN_TASK_CASES])
def test_plan_bad_task(files, out, extra, needles):
    rc, err = run_cli("plan", "--workspace", files["W"], "--out", out, *extra, "--quiet")
    refused(rc, err, *needles, out=out)


MOVE = ["--quintic", "-20", "-15", "--duration", "1", "--quiet"]


def test_plan_never_overwrites_its_inputs(files, tmp_path):
    W, P, B = files["W"], files["P"], files["B"]
    rc, err = run_cli("plan", "--workspace", W, "--out", W, *MOVE)
    refused(rc, err, "W.h5", "is the input file")
    rc, err = run_cli("plan", "--workspace", W, "--params", P, "--out", P, *MOVE)
    refused(rc, err, "P.json", "is the input file")
    rc, err = run_cli("plan", "--workspace", W, "--batch", B, "--out", B, "--quiet")
    refused(rc, err, "tasks.json", "is the input file")
    rc, err = run_cli("plan", "--workspace", W, "--out", pathlib.Path(os.path.relpath(W)), *MOVE)
    refused(rc, err, "is the input file")
    # the figure beside the trajectory may not be an input either, nor the trajectory itself
    rc, err = run_cli("plan", "--workspace", W, "--out", tmp_path / "t.png", *MOVE)
    refused(rc, err, "t.png", "name of its figure", out=tmp_path / "t.png")
    png_ws = shutil.copy(W, tmp_path / "t.png")
    rc, err = run_cli("plan", "--workspace", png_ws, "--out", tmp_path / "t.h5", *MOVE)
    refused(rc, err, "t.png", "is the input file", out=tmp_path / "t.h5")
    # the output's partial name is an input (an interrupted run's file)
    rc, err = run_cli("plan", "--workspace", files["Rp"], "--out", files["R"], *MOVE)
    refused(rc, err, "R.h5.partial", "is the input file")


def test_plan_refuses_unfinished_shard_and_empty_workspaces(files, out, tmp_path):
    for ws, needles in [
        (files["Rp"], ["R.h5.partial", "interrupted run", "dejax workspace --out", "R.h5 --grid 16 16 32", "--resume"]),
        (files["S02"], ["S0of2.h5", "shard 0/2", "dejax workspace-merge"]),
        (files["E"], ["no feasible equilibrium (0 rows)"]),
        (files["dir"], ["is a directory"]),
        (tmp_path / "none.h5", ["none.h5", "does not exist"]),
        (files["T"], ["notes.txt", "not a readable HDF5 file"]),
        (files["P"], ["P.json", "not a readable HDF5 file"]),
        ("", ["''", "empty"]),
    ]:
        rc, err = run_cli("plan", "--workspace", ws, "--out", out, *MOVE)
        refused(rc, err, *needles, out=out)
    a = files["one_alpha"]
    rc, err = run_cli("plan", "--workspace", files["one"], "--out", out, "--quintic", a, a + 0.3, "--duration", "1",
                      "--method", "random", "--parametrization", "paper", "--quiet")
    refused(rc, err, "holds 1 equilibrium", "finer grid", out=out)
    no_marker = _copy_with(files["W"], tmp_path / "nomark.h5", complete=False)
    rc, err = run_cli("plan", "--workspace", no_marker, "--out", out, *MOVE)
    refused(rc, err, "nomark.h5", "not marked complete", out=out)
    rc, err = run_cli("plan", "--workspace", files["W"], "--params", files["Pother"], "--out", out, *MOVE)
    refused(rc, err, "other parameters", "E_beam", out=out)


BATCHES = [
    ('[{"profile": "quintic", "alpha_start_deg": -20, "alpha_end_deg": -15, "duration_s": Infinity}]',
     ["task 0", "duration_s=inf"]),
    ('[{"profile": "sine", "amp_deg": 5, "freq_hz": 1e6, "center_deg": -15, "duration_s": 1}]',
     ["task 0", "frequency_hz=1000000.0"]),
    (('[{"profile": "quintic", "alpha_start_deg": -20, "alpha_end_deg": -15, "duration_s": 1}, '
      '{"profile": "sine", "amp_deg": 0, "freq_hz": 1, "center_deg": -15, "duration_s": 1}]'),
     ["task 1", "amplitude_deg=0"]),
    ('[{"profile": "quintic", "alpha_start_deg": -20, "alpha_end_deg": -15, "duration_s": 1' + "0" * 400 + "}]",
     ["task 0", "duration_s=", "out of range"]),
    ('[{"profile": "quintic", "alpha_start_deg": -20, "alpha_end_deg": -15, "duration_s": 1' + "0" * 5000 + "}]",
     ["tasks.json", "cannot be read"]),
    ('[{"profile": "quintic", "alpha_start_deg": -20, "alpha_end_deg": -15}]', ["task 0", "missing key"]),
    ('[{"profile": "spiral"}]', ["task 0", "'profile'"]),
    ('{"profile": "quintic"}', ["non-empty JSON list"]),
    ("[]", ["non-empty JSON list"]),
    ("[", ["not valid JSON"]),
]


@pytest.mark.parametrize("text, needles", BATCHES, ids=[f"batch{k}" for k in range(len(BATCHES))])
def test_plan_bad_batch_file(files, tmp_path, out, text, needles):
    b = tmp_path / "tasks.json"
    b.write_text(text)
    rc, err = run_cli("plan", "--workspace", files["W"], "--batch", b, "--out", out, "--quiet")
    refused(rc, err, *needles, out=out)


def test_plan_batch_options_and_files(files, out, tmp_path):
    rc, err = run_cli("plan", "--workspace", files["W"], "--batch", files["B"], "--method", "random", "--out", out)
    refused(rc, err, "--batch plans by gradient", out=out)
    rc, err = run_cli("plan", "--workspace", files["W"], "--batch", tmp_path / "none.json", "--out", out)
    refused(rc, err, "none.json", "does not exist", out=out)
    rc, err = run_cli("plan", "--workspace", files["S02"], "--batch", files["B"], "--out", out)
    refused(rc, err, "shard 0/2", out=out)


def test_plan_memory_estimate_refuses_before_planning(files, out, monkeypatch):
    monkeypatch.setattr(_limits, "memory_limit_bytes", lambda: 1 << 30)
    ws = dejax.load_workspace(files["W"])
    lo, hi = ws.alpha_range_deg()
    task = dejax.Quintic(lo, hi, 60.0)
    with pytest.raises(dejax.PlanningError, match=r"600001 samples.*GiB of memory, more than the 1 GiB"):
        dejax.plan(dejax.Params(), ws, task)
    with pytest.raises(dejax.PlanningError, match="batch of 2 tasks"):
        dejax.plan_batch(dejax.Params(), ws, [dejax.Quintic(lo, hi, 30.0)] * 2)


# ------------------------------------------------------------------------------------------- the Python API

def test_api_planning_errors(files):
    p, ws = dejax.Params(), dejax.load_workspace(files["W"])
    lo, hi = ws.alpha_range_deg()
    task = dejax.Quintic(lo, hi, 0.5)
    empty, shard = dejax.load_workspace(files["E"]), dejax.load_workspace(files["S02"])
    one, a = dejax.load_workspace(files["one"]), files["one_alpha"]
    for call, match in [
        (lambda: dejax.plan(p, empty, task), "0 rows"),
        (lambda: dejax.plan(p, one, dejax.Quintic(a, a + 0.3, 0.5), method="random", parametrization="paper"),
         "holds 1 equilibrium"),
        (lambda: dejax.plan_batch(p, one, [dejax.Quintic(a, a + 0.3, 0.5)]), "task 0: the workspace holds 1"),
        (lambda: dejax.plan(p, shard, task), "shard 0/2"),
        (lambda: dejax.plan(p, "W.h5", task), "must be a dejax.Workspace"),
        (lambda: dejax.plan(p, ws, (lo, hi, 1.0)), "dejax.Quintic or dejax.Sine"),
        (lambda: dejax.plan(p, ws, task, max_iter=-1), "max_iter=-1"),
        (lambda: dejax.plan(p, ws, task, max_iter=10**9), "max_iter=1000000000"),
        (lambda: dejax.plan(p, ws, task, max_iter=2.5), "max_iter=2.5"),
        (lambda: dejax.plan(p, ws, task, method="random", seed=-3), "seed=-3"),
        (lambda: dejax.plan(p, ws, task, seed="x"), "seed='x'"),
        (lambda: dejax.plan_batch(p, ws, [task], max_iter=-2), "max_iter=-2"),
        (lambda: dejax.plan_batch(p, ws, []), "no tasks"),
        (lambda: dejax.plan(dejax.Params(E_beam=35e6), ws, task), "other parameters"),
    ]:
        with pytest.raises(dejax.PlanningError, match=match) as exc:
            call()
        assert "\n" not in str(exc.value)
    assert issubclass(dejax.PlanningError, ValueError)


def test_api_task_objects_reject_huge_integers():
    with pytest.raises(dejax.PlanningError, match="alpha_start_deg=1000"):
        dejax.Quintic(10**400, 0.0, 1.0)
    with pytest.raises(dejax.PlanningError, match="duration_s"):
        dejax.Sine(5.0, 1.0, 10**400)


_numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6),
                     st.sampled_from([0.0, -0.0, 1e-300, 1e308, 89.99, 90.0, 500.0, 500.0001, 60.0, 60.0001]))


@FAST
@given(a0=_numbers, a1=_numbers, t=_numbers)
def test_api_quintic_fuzz(a0, a1, t):
    try:
        q = dejax.Quintic(a0, a1, t)
    except dejax.PlanningError as exc:
        msg = str(exc)
        assert "\n" not in msg and any(n in msg for n in ("alpha_start_deg", "alpha_end_deg", "duration_s"))
        return
    assert abs(q.alpha_start_deg) < 90 and abs(q.alpha_end_deg) < 90
    assert abs(q.alpha_end_deg - q.alpha_start_deg) >= _limits.MIN_MOVE_DEG
    assert _limits.MIN_DURATION_S <= q.duration_s <= _limits.MAX_DURATION_S


@FAST
@given(amp=_numbers, f=_numbers, t=_numbers, c=_numbers)
def test_api_sine_fuzz(amp, f, t, c):
    try:
        s = dejax.Sine(amp, f, t, center=c)
    except dejax.PlanningError as exc:
        msg = str(exc)
        assert "\n" not in msg
        assert any(n in msg for n in ("amplitude_deg", "frequency_hz", "duration_s", "center"))
        return
    assert 0 < s.frequency_hz <= _limits.MAX_FREQUENCY_HZ
    assert 1 / s.frequency_hz >= _limits.MIN_SAMPLES_PER_PERIOD * _limits.PLAN_DT_S * (1 - 1e-12)
    assert abs(s.center) + abs(s.amplitude_deg) < 90 and abs(s.amplitude_deg) >= _limits.MIN_MOVE_DEG
    assert _limits.plan_samples(s.duration_s) <= _limits.plan_samples(_limits.MAX_DURATION_S)


_FIELDS = list(dejax.Params().to_dict())
_param_values = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.floats(min_value=1e150, max_value=1e308), st.floats(min_value=0, max_value=1e-150),
                          st.integers(-10**3, 10**3))


@FAST
@given(values=st.dictionaries(st.sampled_from(_FIELDS), _param_values, min_size=1, max_size=3))
def test_params_fuzz(values):
    """A parameter set is valid with finite, positive derived quantities, or refused naming a given field."""
    try:
        p = dejax.Params(**values)
    except dejax.ParamsError as exc:
        msg = str(exc)
        assert "\n" not in msg and any(k in msg for k in values), msg
        return
    for derived in ("EI", "beam_d", "A0", "gamma", "u_max"):
        v = float(getattr(p, derived))
        assert math.isfinite(v) and v > 0


@FAST
@given(values=st.dictionaries(st.sampled_from(_FIELDS), st.one_of(
    st.sampled_from([float("nan"), float("inf"), -float("inf"), -1.0, 1e308]), st.floats(max_value=-1e-3)),
    min_size=1, max_size=2))
def test_params_file_fuzz_through_the_cli(tmp_path_factory, values):
    """Parameter files the library refuses are refused by the CLI as one line naming the key."""
    d = tmp_path_factory.mktemp("pf")
    pf = d / "p.json"
    pf.write_text(json.dumps(values))
    before = digest(pf)
    try:
        dejax.load_params(pf)
    except dejax.ParamsError as exc:
        expected = str(exc)
    else:
        return  # a valid robot (e.g. a negative C20): nothing to refuse, and no workspace is run here
    o = d / "o.h5"
    rc, err = run_cli("workspace", "--params", pf, "--grid", "10", "10", "20", "--out", o, "--quiet")
    refused(rc, err, expected, out=o)
    assert digest(pf) == before


_grid_counts = st.one_of(st.integers(-5, 5), st.integers(2, 10**7), st.sampled_from([True, 2.0, "3"]))
_grid_bounds = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-100, 100))


@FAST
@given(n=st.tuples(_grid_counts, _grid_counts, _grid_counts), b=st.tuples(*[_grid_bounds] * 4))
def test_grid_fuzz(n, b):
    try:
        g = dejax.Grid(*n, lam_lo=b[0], lam_hi=b[1], alpha_lo_deg=b[2], alpha_hi_deg=b[3])
    except dejax.WorkspaceError as exc:
        assert "\n" not in str(exc)
        return
    assert all(2 <= k <= _limits.MAX_GRID_COUNT for k in (g.n1, g.n2, g.na))
    assert 1 < g.lam_lo < g.lam_hi <= _limits.MAX_STRETCH and -90 < g.alpha_lo_deg < g.alpha_hi_deg < 90
    assert np.all(np.isfinite(g.lam_values(3))) and np.all(np.isfinite(g.alpha_values()))


def test_api_workspace_errors_before_allocation(tmp_path):
    p = dejax.Params()
    for call, match in [
        (lambda: dejax.compute_workspace(p, dejax.Grid(100000, 100000, 100000)), "GiB of memory"),
        (lambda: dejax.compute_workspace(p, dejax.Grid(10, 10, 20), shard=(0, 2.0)), "pair of integers"),
        (lambda: dejax.compute_workspace(p, dejax.Grid(10, 10, 20), shard=(0,)), "pair of integers"),
        (lambda: dejax.compute_workspace(p, dejax.Grid(10, 10, 20), levels=1.5), "levels=1.5"),
        (lambda: dejax.compute_workspace(p, dejax.Grid(10, 10, 20), shard=(0, 101)), "shard count 101"),
        (lambda: dejax.compute_workspace(p, (10, 10, 20)), "must be a dejax.Grid"),
        (lambda: io.stream_workspace(tmp_path / "w.h5", p, dejax.Grid(100000, 100000, 100000)), "GiB"),
    ]:
        with pytest.raises(dejax.WorkspaceError, match=match):
            call()
    assert not list(tmp_path.iterdir())


def test_api_file_errors(files, tmp_path):
    ws = dejax.load_workspace(files["W"])
    for call, match in [
        (lambda: ws.save("/dev/null"), "not a regular file"),
        (lambda: ws.save(""), "empty"),
        (lambda: ws.save(tmp_path), "is a directory"),
        (lambda: dejax.load_workspace(files["Rp"]), "interrupted run"),
        (lambda: dejax.load_workspace(files["dir"]), "is a directory"),
        (lambda: io.merge_workspaces([files["S02"], files["S13"]], tmp_path / "m.h5"), "different shard counts"),
        (lambda: io.merge_workspaces([files["S02"], files["S12"]], files["S02"]), "is the input file"),
        (lambda: io.check_writable(tmp_path / "a.h5", [tmp_path / "a.h5.partial"]), "partial file"),
    ]:
        with pytest.raises(ValueError, match=match) as exc:
            call()
        assert isinstance(exc.value, (io.FileError, dejax.WorkspaceError)) and "\n" not in str(exc.value)
    assert issubclass(io.FileError, ValueError)
    assert not list(tmp_path.iterdir())


def test_documented_limits_match_the_model():
    from dejax import simulate

    assert _limits.PLAN_DT_S == simulate.DEFAULT_DT
    assert _limits.MAX_FREQUENCY_HZ == 500.0
    assert _limits.plan_samples(_limits.MAX_DURATION_S) == 600_001


def test_negative_values_reach_their_own_check():
    ap = cli.build_parser()
    args = ap.parse_args(["workspace", "--out", "w.h5", "--shard", "-1/4", "--alpha", "-inf", "-1e1"])
    assert args.shard == (-1, 4) and args.alpha == [-math.inf, -10.0]


# ------------------------------------------------------------------------------------------------ Ctrl-C

def test_second_run_and_sigint_while_a_workspace_runs(tmp_path):
    """A second run to the same --out is refused while the first runs (its partial file untouched);
    Ctrl-C then stops the first within seconds: exit 130, one line, nothing under --out, the partial
    file kept, readable, with its resume record."""
    out = tmp_path / "w.h5"
    cmd = [sys.executable, "-m", "dejax", "workspace", "--out", str(out), "--grid", "100", "100", "1024",
           "--chunk-points", "640"]
    # The job gets SIGINT's default disposition: a runner started in the background of a
    # non-interactive shell ignores SIGINT, and Python would leave an inherited SIG_IGN in place.
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        first = proc.stderr.readline()  # the progress bar's first line: the chunk loop is running
        assert first.startswith("workspace ["), first
        rc, err = run_cli(*cmd[3:], "--quiet")
        refused(rc, err, "w.h5.partial", "locked", "another job")
        rc, err = run_cli(*cmd[3:], "--quiet", "--resume")
        refused(rc, err, "w.h5.partial", "locked")
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        rest = proc.communicate(timeout=60)[1]
        waited = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, rest
    assert rest.strip().splitlines()[-1] == "dejax: interrupted" and "Traceback" not in rest
    assert waited < 5.0, waited
    assert not out.exists() and io.partial_path(out).exists()
    with h5py.File(io.partial_path(out), "r") as f:
        assert json.loads(f.attrs["progress"])["blocks"] > 0


# --------------------------------------------------------------------------------------- dejax reproduce

def test_reproduce_bad_output_folders(files):
    for o, needles in [("", ["''", "empty"]), (files["T"], ["notes.txt", "not a directory"]),
                       ("/dev/null", ["/dev/null", "not a directory"])]:
        rc, err = run_cli("reproduce", "--out", o, "--quiet")
        refused(rc, err, *needles)
