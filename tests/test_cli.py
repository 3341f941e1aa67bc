"""The command line: help, version, user errors (exit 2, one line, no partial file)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

import dejax
from dejax import cli, io


def run(*args):
    return subprocess.run([sys.executable, "-m", "dejax.cli", *args], capture_output=True, text=True)


def test_help_and_version():
    r = run("--help")
    assert r.returncode == 0 and "workspace" in r.stdout
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("dejax ")
    for sub in ("workspace", "workspace-merge", "plot-workspace"):
        assert run(sub, "--help").returncode == 0


@pytest.mark.parametrize("extra, message", [
    (["--grid", "1", "10", "10"], "n1=1 must be an integer >= 2"),
    (["--stretch", "1.0", "1.5"], "must be > 1"),
    (["--stretch", "1.6", "1.2"], "inverted"),
    (["--alpha", "10", "-10"], "alpha range"),
    (["--shard", "2/2"], "shard 2/2 is invalid"),
    (["--shard", "x"], "invalid shard"),
    (["--levels", "-1"], "levels=-1"),
])
def test_workspace_bad_input(tmp_path, extra, message):
    out = tmp_path / "w.h5"
    r = run("workspace", "--out", str(out), "--grid", "10", "10", "10", *extra, "--quiet")
    assert r.returncode == 2
    assert message in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) <= 2
    assert not out.exists() and not io.partial_path(out).exists()


def test_bad_parameter_file_and_unwritable_output(tmp_path):
    bad = tmp_path / "p.json"
    bad.write_text(json.dumps({"Lb": 0.04, "colour": "red"}))
    r = run("workspace", "--out", str(tmp_path / "w.h5"), "--params", str(bad), "--quiet")
    assert r.returncode == 2 and "unknown parameter 'colour'" in r.stderr
    r = run("workspace", "--out", str(tmp_path / "missing" / "w.h5"), "--quiet")
    assert r.returncode == 2 and "does not exist" in r.stderr
    r = run("workspace", "--out", str(tmp_path), "--quiet")
    assert r.returncode == 2 and "is a directory" in r.stderr


def test_workspace_plot_and_merge_end_to_end(tmp_path):
    out = tmp_path / "w.h5"
    r = run("workspace", "--out", str(out), "--grid", "20", "20", "40")
    assert r.returncode == 0, r.stderr
    assert "feasible" in r.stdout and "workspace [" in r.stderr  # summary and progress bar
    fig = tmp_path / "w.png"
    assert run("plot-workspace", str(out), "--out", str(fig), "--quiet").returncode == 0
    assert fig.stat().st_size > 10_000
    shards = []
    for i in range(2):
        s = tmp_path / f"s{i}.h5"
        assert run("workspace", "--out", str(s), "--grid", "20", "20", "40", "--shard", f"{i}/2", "--quiet").returncode == 0
        shards.append(str(s))
    r = run("workspace-merge", *shards, "--out", str(tmp_path / "m.h5"), "--quiet")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "m.h5").exists()


def test_plot_workspace_bad_file(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    r = run("plot-workspace", str(junk), "--out", str(tmp_path / "f.png"))
    assert r.returncode == 2 and "not a readable HDF5 file" in r.stderr
    r = run("plot-workspace", str(tmp_path / "none.h5"), "--out", str(tmp_path / "f.png"))
    assert r.returncode == 2 and "does not exist" in r.stderr


def test_main_returns_2_on_user_error(capsys):
    assert cli.main(["workspace", "--out", "/nonexistent-dir/x.h5", "--quiet"]) == 2
    assert "dejax: error:" in capsys.readouterr().err


def test_bad_dejax_workers_is_a_user_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DEJAX_WORKERS", "0")  # read by _lanes.env_workers (not cached); undone after
    assert cli.main(["workspace", "--out", str(tmp_path / "w.h5"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "DEJAX_WORKERS='0' must be a positive integer" in err and "Traceback" not in err
    assert not (tmp_path / "w.h5").exists()


def test_the_console_script_keeps_its_output_exit_code_and_exit_handlers(tmp_path):
    # run() ends the process with os._exit: what the command printed, its exit code and the exit
    # handlers (here one that writes a file) must all survive that.
    marker, out = tmp_path / "atexit.txt", tmp_path / "w.h5"
    code = ("import atexit, sys; from dejax.cli import run; "
            f"atexit.register(lambda: open({str(marker)!r}, 'w').write('ran')); sys.argv[0] = 'dejax'; run()")
    r = subprocess.run([sys.executable, "-c", code, "workspace", "--out", str(out), "--grid", "10", "10", "10"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "feasible" in r.stdout and r.stdout.endswith("\n")  # the summary's last line arrived
    assert marker.read_text() == "ran" and io.load_workspace(out).q.shape[1] == 3
    marker.unlink()
    r = subprocess.run([sys.executable, "-c", code, "workspace", "--out", str(tmp_path / "no" / "w.h5")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.startswith("dejax: error:") and marker.read_text() == "ran"


@pytest.mark.parametrize("unbuffered", [False, True])
def test_a_closed_standard_output_ends_with_141_and_no_traceback(tmp_path, unbuffered):
    # Buffered, the summary meets the closed pipe in run()'s flush; unbuffered, in main()'s print.
    out = tmp_path / "w.h5"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"}
    if unbuffered:
        env["PYTHONUNBUFFERED"] = "1"
    proc = subprocess.Popen([sys.executable, "-m", "dejax", "workspace", "--out", str(out), "--grid", "10", "10", "10"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    proc.stdout.close()  # the reader goes away before the summary is printed (``dejax ... | head -0``)
    err = proc.stderr.read().decode()
    assert proc.wait() == 141, err
    assert "Traceback" not in err and "BrokenPipe" not in err
    assert io.load_workspace(out).q.shape[1] == 3  # the file was written before the summary


@pytest.fixture(scope="module")
def small_workspace(tmp_path_factory):
    out = tmp_path_factory.mktemp("plan") / "w.h5"
    assert run("workspace", "--out", str(out), "--grid", "100", "100", "200", "--quiet").returncode == 0
    return out


def test_plan_end_to_end(tmp_path, small_workspace):
    out = tmp_path / "traj.h5"
    r = run("plan", "--workspace", str(small_workspace), "--out", str(out), "--quintic", "-24.27", "-15",
            "--duration", "1", "--method", "random", "--max-iter", "3", "--quiet")
    assert r.returncode == 0, r.stderr
    import h5py
    with h5py.File(out, "r") as f:
        assert bool(f.attrs["feasible"]) and f.attrs["method"] == "random"
        n = f["t"].shape[0]
        for name in ("planned/q", "planned/z", "planned/u", "planned/voltage", "closed_loop/q", "closed_loop/u"):
            assert f[name].shape[0] == n
        for key in ("iterations", "hump", "params", "gains"):
            assert key in f.attrs
    assert out.with_suffix(".png").stat().st_size > 10_000


def test_a_plan_that_needed_no_step_has_no_loss_figure(tmp_path, small_workspace):
    # The one-side band plan is inside U and tracked as planned: no gradient step, so no loss figure
    # (its history is the one evaluation), and an earlier run's figure of that name is removed. A
    # crossing that took steps writes one (test_plan_across_the_straight_pose_goes_to_input_space_end_to_end).
    out = tmp_path / "side.h5"
    stale = tmp_path / "side_loss.png"
    stale.write_bytes(b"an earlier run's figure")
    r = run("plan", "--workspace", str(small_workspace), "--out", str(out), "--quintic", "-24.27", "-15",
            "--duration", "0.5")
    assert r.returncode == 0, r.stderr
    assert f"wrote {out} and {out.with_suffix('.png')} (no gradient steps were needed: no loss figure)" in r.stdout
    assert out.with_suffix(".png").stat().st_size > 10_000 and not stale.exists()
    import h5py
    with h5py.File(out, "r") as f:
        assert f["refine_history/loss"].shape == (1,)


@pytest.mark.parametrize("extra, message", [
    (["--quintic", "-24", "-15", "--duration", "0"], "must be > 0"),
    (["--quintic", "-24", "40", "--duration", "1"], "outside the workspace's range"),
    (["--quintic", "-24", "-15", "--duration", "1", "--method", "annealing"], "invalid choice"),
    (["--sine", "2", "0", "--duration", "1"], "frequency"),
    (["--quintic", "-24", "24", "--duration", "1", "--parametrization", "input", "--method", "random"],
     "use it with method 'gradient'"),
])
def test_plan_bad_input(tmp_path, small_workspace, extra, message):
    out = tmp_path / "t.h5"
    r = run("plan", "--workspace", str(small_workspace), "--out", str(out), *extra, "--quiet")
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not out.exists() and not io.partial_path(out).exists()


def test_plan_across_the_straight_pose_goes_to_input_space_end_to_end(tmp_path, small_workspace):
    # The default parametrization (auto) on a sine about 2° ± 5°, across the straight pose: it is
    # planned in input space (the path with the most set-up: the band's start and tangent). Two
    # Adam steps only: this checks the routing, the file, the figures and the read-back, not
    # convergence (tests/test_crossing.py does, on both kinds of task).
    profile, report_key = ["--sine", "5", "1", "--center", "2", "--duration", "0.5"], "alpha_track_error_deg"
    out = tmp_path / "cross.h5"
    r = run("plan", "--workspace", str(small_workspace), "--out", str(out), *profile, "--max-iter", "2", "--quiet")
    assert r.returncode == 0, r.stderr
    import h5py
    with h5py.File(out, "r") as f:
        assert f.attrs["parametrization"] == "input" and f.attrs["method"] == "gradient"
        assert f["planned/input_coefficients"].shape == (2, 25)
        assert report_key in json.loads(f.attrs["report"])
        assert (f["planned/u"][:] >= 0).all() and (f["planned/u"][:] <= dejax.Params().u_max).all()
        stored_q = f["planned/q"][:]
    assert out.with_name("cross_loss.png").stat().st_size > 10_000
    # the stored plan reads back and re-plans to the same trajectory
    from dejax.planning import input_space

    task, theta, cfg = input_space.plan_record(*io.read_input_plan(out))
    assert int(task.kind) == input_space.TRACK_SINE and theta.shape == (2, 25)
    pl = input_space.plan(dejax.Params(), task, theta, cfg)
    assert np.abs(np.asarray(pl.q) - stored_q).max() < 1e-12


def test_plan_batch_end_to_end(tmp_path, small_workspace):
    # --batch (gradient refinement, the default method, --parametrization auto) on two tasks on one
    # side, which the band refinement solves: one HDF5 with a group per task and the per-task summary.
    import h5py

    tasks = tmp_path / "tasks.json"
    tasks.write_text(json.dumps([
        {"profile": "quintic", "alpha_start_deg": -24.27, "alpha_end_deg": -15, "duration_s": 0.5},
        {"profile": "sine", "amp_deg": 3, "freq_hz": 1, "center_deg": -18, "duration_s": 0.5}]))
    out = tmp_path / "b.h5"
    r = run("plan", "--workspace", str(small_workspace), "--out", str(out), "--batch", str(tasks),
            "--max-iter", "5", "--quiet")
    assert r.returncode == 0, r.stderr
    with h5py.File(out, "r") as f:
        assert f["summary/feasible"][:].all() and f["summary/succeeded"][:].all() and "task_001/planned/u" in f
        assert [x.decode() for x in f["summary/parametrization"][:]] == ["band", "band"]


@pytest.mark.parametrize("content, message", [
    ("[", "not valid JSON"),
    ("[]", "non-empty JSON list"),
    ('[{"profile": "spiral"}]', "'profile' must be"),
    ('[{"profile": "sine", "amp_deg": 3, "freq_hz": 1, "center_deg": 0, "duration_s": 1, "x": 1}]', "unknown key"),
    ('[{"profile": "quintic", "alpha_start_deg": -24, "alpha_end_deg": -15, "duration_s": 0}]', "must be > 0"),
    ('[{"profile": "quintic", "alpha_start_deg": "a", "alpha_end_deg": -15, "duration_s": 1}]', "must be a number"),
])
def test_plan_batch_bad_tasks(tmp_path, small_workspace, content, message):
    tasks = tmp_path / "tasks.json"
    tasks.write_text(content)
    out = tmp_path / "b.h5"
    r = run("plan", "--workspace", str(small_workspace), "--out", str(out), "--batch", str(tasks), "--quiet")
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


def test_plan_bad_workspace(tmp_path, small_workspace):
    r = run("plan", "--workspace", str(tmp_path / "none.h5"), "--out", str(tmp_path / "t.h5"),
            "--quintic", "-24", "-15", "--duration", "1")
    assert r.returncode == 2 and "does not exist" in r.stderr
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"m": 0.03}))
    r = run("plan", "--workspace", str(small_workspace), "--out", str(tmp_path / "t.h5"), "--params", str(p),
            "--quintic", "-24", "-15", "--duration", "1")
    assert r.returncode == 2 and "other parameters" in r.stderr


def test_auto_reason_says_why_a_planner_was_kept(params):
    # The line 'dejax plan' prints under --parametrization auto, on stand-in results.
    from conftest import stand_in_result
    from dejax.cli import _plan

    def result(par, ok, task):
        r = stand_in_result(par, ok)
        return dejax.PlanResult(task, params, ok, ok, "", par, "gradient", None, None, 0.0, 0, 0.0, r)

    assert _plan._auto_reason(result("input", True, dejax.Quintic(-20.0, 20.0, 1.0))) == \
        " (the alpha range holds the straight pose)"
    assert _plan._auto_reason(result("input", True, dejax.Sine(2.0, 2.0, 1.0, center=16.0))) == \
        " (the band refinement did not succeed)"
    assert _plan._auto_reason(result("band", True, dejax.Quintic(-24.0, -15.0, 1.0))) == ""
    assert _plan._auto_reason(result("band", False, dejax.Quintic(-24.0, -15.0, 1.0))) == \
        " (the input-space planner did not succeed either)"


def test_compilation_cache_folder_and_threshold(tmp_path, monkeypatch):
    # dejax.enable_cache, the persistent XLA cache: a per-CPU subfolder of $DEJAX_CACHE_DIR that keeps every
    # program (minimum compile time 0) unless JAX's own variable sets the minimum; an empty
    # DEJAX_CACHE_DIR turns it off; a cache folder set through JAX (here: the test session's) wins.
    import jax

    session = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    assert dejax.enable_cache() == session[0]
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
        monkeypatch.setenv("DEJAX_CACHE_DIR", "")
        assert dejax.enable_cache() is None and jax.config.jax_compilation_cache_dir is None
        monkeypatch.setenv("DEJAX_CACHE_DIR", str(tmp_path / "c"))
        monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
        folder = dejax.enable_cache()
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 1.0  # the user's choice stays
        jax.config.update("jax_compilation_cache_dir", None)
        monkeypatch.delenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS")
        assert dejax.enable_cache() == folder and jax.config.jax_compilation_cache_dir == folder
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0.0
        assert (tmp_path / "c").is_dir() and folder.startswith(str(tmp_path / "c")) and len(list((tmp_path / "c").iterdir())) == 1
    finally:
        jax.config.update("jax_compilation_cache_dir", session[0])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", session[1])


def test_plan_exports_the_tvlqr_gain_schedule(tmp_path, small_workspace):
    # --controller tvlqr: the trajectory file carries /controller (t, x_ref, u_ff, K, Ki, rate_hz) at the
    # requested rate; a rate that does not divide the plan's samples, or --rate without tvlqr, is refused.
    import h5py

    out = tmp_path / "t.h5"
    base = ("plan", "--workspace", str(small_workspace), "--quintic", "-24.27", "-15", "--duration", "0.5",
            "--method", "random", "--max-iter", "2", "--quiet")
    r = run(*base, "--out", str(out), "--controller", "tvlqr", "--rate", "500")
    assert r.returncode == 0, r.stderr
    with h5py.File(out, "r") as f:
        c = f["controller"]
        n = c["t"].shape[0]
        assert c.attrs["rate_hz"] == 500.0 and c["x_ref"].shape == (n, 6) and c["u_ff"].shape == (n, 2)
        assert c["K"].shape == (n, 2, 6) and c["Ki"].shape == (n, 2, 2) and n >= 0.5 * 500
        assert (c["u_ff"][:] >= 0).all() and (c["u_ff"][:] <= dejax.Params().u_max).all()
    for extra, message in [(("--controller", "tvlqr", "--rate", "3000"), "3000"),
                           (("--rate", "1000"), "use it with --controller tvlqr")]:
        bad = tmp_path / "bad.h5"
        r = run(*base, "--out", str(bad), *extra)
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not bad.exists()
