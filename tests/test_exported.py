"""The exported-program cache (dejax._optimise.exported): programs kept between runs, never stale,
never corrupt, never shared across configurations."""

import os
import pathlib
import subprocess
import sys
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dejax
from dejax._optimise import exported as E


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """An empty cache folder of its own, and a count of the programs exported (traced) while in use."""
    monkeypatch.setattr(dejax._cache, "enable_cache", lambda: str(tmp_path))
    monkeypatch.delenv(E.ENV_SWITCH, raising=False)
    calls = {"export": 0}
    real = jax.export.export

    def counting(*args, **kwargs):
        calls["export"] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(jax.export, "export", counting)
    calls["root"] = tmp_path
    return calls


def _f(p, x, y):
    """A small pytree function with a loop, a solve and a Params argument."""
    def body(c, _):
        return c * 0.5 + jnp.sin(c) * p.Lb, None

    c, _ = jax.lax.scan(body, x, None, length=5)
    return {"c": c, "s": jnp.linalg.solve(y @ y.T + jnp.eye(3), x[:3])}


def _args(n=4):
    rng = np.random.default_rng(0)
    return dejax.Params(), rng.normal(size=n), rng.normal(size=(3, 3))


def _entries(root):
    return sorted(pathlib.Path(root).rglob("*.exp"))


def test_same_result_as_jit_and_loaded_without_tracing(cache):
    args = _args()
    want = jax.jit(_f)(*args)
    got = E.exported(_f, name="t.f")(*args)
    assert cache["export"] == 1 and len(_entries(cache["root"])) == 1
    # A new process is a new ExportedFunction: it loads the entry and exports nothing.
    again = E.exported(_f, name="t.f")(*args)
    assert cache["export"] == 1
    for out in (got, again):
        np.testing.assert_allclose(out["c"], want["c"], rtol=1e-15, atol=0)
        np.testing.assert_allclose(out["s"], want["s"], rtol=1e-15, atol=0)


def test_a_new_signature_static_or_name_is_its_own_entry(cache):
    E.exported(_f, name="t.f")(*_args(4))
    E.exported(_f, name="t.f")(*_args(5))  # another shape
    E.exported(_f, name="t.f", static=(1,))(*_args(4))  # another static configuration
    E.exported(_f, name="t.g")(*_args(4))  # another function
    p, x, y = _args(4)
    E.exported(_f, name="t.f")(p, x.astype(np.float32), y)  # another dtype
    assert cache["export"] == 5 and len(_entries(cache["root"])) == 5


def test_changed_source_or_jax_version_never_loads_an_old_program(cache, monkeypatch):
    args = _args()
    E.exported(_f, name="t.f")(*args)
    monkeypatch.setattr(E, "source_hash", lambda: "another source")
    E.exported(_f, name="t.f")(*args)
    assert cache["export"] == 2
    monkeypatch.setattr(E, "_environment", lambda: "jax 0.0.0 jaxlib 0.0.0 backend cpu")
    E.exported(_f, name="t.f")(*args)
    assert cache["export"] == 3
    assert len(list((cache["root"] / "exported").iterdir())) == 3  # one folder per version


def test_an_entry_under_another_key_is_not_loaded(cache):
    args = _args()
    fn = E.exported(_f, name="t.f")
    fn(*args)
    key = E.entry_key("t.f", (), E.signature(args))
    path = next(iter(_entries(cache["root"])))
    assert E.load(str(path), key) is not None
    assert E.load(str(path), key + "x") is None  # e.g. a hash collision: the stored key must match


@pytest.mark.parametrize("damage", ["garbage", "truncated", "empty", "flipped", "bad pickle"])
def test_a_corrupt_entry_is_rebuilt_never_raised(cache, damage):
    args = _args()
    want = jax.jit(_f)(*args)
    E.exported(_f, name="t.f")(*args)
    path = _entries(cache["root"])[0]
    blob = path.read_bytes()
    if damage == "garbage":
        bad = os.urandom(len(blob))
    elif damage == "truncated":
        bad = blob[: len(blob) // 2]
    elif damage == "empty":
        bad = b""
    elif damage == "flipped":  # one byte of the payload: the checksum no longer matches
        bad = blob[:-10] + bytes([blob[-10] ^ 0xFF]) + blob[-9:]
    else:  # a well-formed header over a payload that is not a pickle
        import hashlib

        payload = b"not a pickle"
        bad = E.MAGIC + hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload
    path.write_bytes(bad)
    got = E.exported(_f, name="t.f")(*args)
    assert cache["export"] == 2  # rebuilt
    np.testing.assert_allclose(got["c"], want["c"], rtol=1e-15, atol=0)
    assert path.read_bytes() != bad  # and rewritten whole
    assert E.load(str(path), E.entry_key("t.f", (), E.signature(args))) is not None


def test_concurrent_writers_leave_one_whole_entry(cache):
    args = _args()
    exp = jax.export.export(jax.jit(_f))(*args)
    key = E.entry_key("t.f", (), E.signature(args))
    base = E.folder()
    path = E._file_of(base, "t.f", key)
    errors, loaded = [], []

    def writer():
        for _ in range(20):
            if not E.store(path, exp, key):
                errors.append("store failed")

    def reader():
        for _ in range(40):
            try:
                got = E.load(path, key)
            except Exception as exc:  # noqa: BLE001 - load must never raise
                errors.append(repr(exc))
            else:
                loaded.append(got is not None)

    threads = [threading.Thread(target=writer) for _ in range(4)] + [threading.Thread(target=reader) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert E.load(path, key) is not None
    assert [p.name for p in pathlib.Path(base).iterdir()] == [os.path.basename(path)]  # no temporary files left


_CHILD = """
import sys, numpy as np, jax, dejax
from dejax._optimise import exported as E
dejax._cache.enable_cache = lambda: sys.argv[1]
f = lambda x: {"y": jax.numpy.cumsum(jax.numpy.sin(x)) * 2.0}
out = E.exported(f, name="t.proc")(np.arange(64.0))
print(float(out["y"][-1]))
"""


def test_processes_writing_the_same_entry_at_once(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-c", _CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
             for _ in range(3)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs)
    want = float(np.cumsum(np.sin(np.arange(64.0)))[-1] * 2.0)
    assert [float(o) for o in outs] == pytest.approx([want] * 3, rel=1e-14)
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) == 1 and files[0].suffix == ".exp"
    # A fourth process loads it.
    out = subprocess.run([sys.executable, "-c", _CHILD, str(tmp_path)], capture_output=True, text=True, check=True)
    assert float(out.stdout) == pytest.approx(want, rel=1e-14)


def test_switched_off_it_writes_nothing_and_gives_the_same(cache, monkeypatch):
    monkeypatch.setenv(E.ENV_SWITCH, "0")
    args = _args()
    got = E.exported(_f, name="t.f")(*args)
    assert cache["export"] == 0 and _entries(cache["root"]) == []
    np.testing.assert_allclose(got["c"], jax.jit(_f)(*args)["c"], rtol=1e-15, atol=0)


def test_xla_cache_off_means_no_exported_cache(monkeypatch):
    monkeypatch.setattr(dejax._cache, "enable_cache", lambda: None)
    assert E.folder() is None
    assert float(E.exported(lambda x: x * 2.0, name="t.off")(np.float64(3.0))) == 6.0


def test_inside_a_transformation_it_traces_through(cache):
    fn = E.exported(lambda x: jnp.sum(jnp.sin(x) ** 2), name="t.grad")
    x = np.linspace(0.0, 1.0, 5)
    np.testing.assert_allclose(jax.grad(fn)(x), 2.0 * np.sin(x) * np.cos(x), rtol=1e-14)
    np.testing.assert_allclose(jax.jit(fn)(x), np.sum(np.sin(x) ** 2), rtol=1e-14)
    assert cache["export"] == 0


def test_old_versions_are_pruned(cache, monkeypatch):
    args = (np.float64(1.0),)
    for i in range(E.KEEP_VERSIONS + 3):
        monkeypatch.setattr(E, "source_hash", lambda i=i: f"source {i}")
        E.exported(lambda x: x + 1.0, name="t.prune")(*args)
        os.utime(E.folder(), (i + 1.0, i + 1.0))  # strictly increasing use times
    kept = list((cache["root"] / "exported").iterdir())
    assert len(kept) == E.KEEP_VERSIONS + 1
    assert E.folder() in [str(k) for k in kept]


def test_the_source_hash_is_the_package_tree_hash():
    root = pathlib.Path(dejax.__file__).resolve().parent
    assert E.source_hash.__wrapped__() == E.tree_hash(root)  # (uncached: the files may change while tests run)
    assert len(list(root.rglob("*.py"))) > 20  # the walk finds the package's modules


def test_tree_hash_changes_with_any_file(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.py").write_text("y = 2\n")
    h0 = E.tree_hash(tmp_path)
    (tmp_path / "sub" / "b.py").write_text("y = 3\n")
    h1 = E.tree_hash(tmp_path)
    (tmp_path / "sub" / "c.py").write_text("")
    h2 = E.tree_hash(tmp_path)
    (tmp_path / "notes.txt").write_text("not source")
    assert len({h0, h1, h2}) == 3 and E.tree_hash(tmp_path) == h2


def test_an_entry_holding_another_program_is_rebuilt(cache):
    args = _args()
    want = jax.jit(_f)(*args)
    key = E.entry_key("t.f", (), E.signature(args))
    other = jax.export.export(jax.jit(lambda x: x + 1.0))(np.zeros(7))  # right key, wrong program
    assert E.store(E._file_of(E.folder(), "t.f", key), other, key)
    got = E.exported(_f, name="t.f")(*args)
    np.testing.assert_allclose(got["s"], want["s"], rtol=1e-15, atol=0)
    assert cache["export"] == 2  # the stand-in and the rebuild
    again = E.exported(_f, name="t.f")(*args)  # and the rebuilt entry is the right one
    np.testing.assert_allclose(again["s"], want["s"], rtol=1e-15, atol=0)
    assert cache["export"] == 2


def test_tvlqr_designs_of_two_tolerances_are_two_entries_loaded_back(cache, monkeypatch):
    # The design's programs close over the rate and the Tolerances (e.g. the disturbance setting):
    # two Tolerances must be two entries, each loaded back unchanged, and each as the plain jit.
    from test_sampled import P, make_plan

    from dejax.control import _tvlqr as tv

    plan = make_plan()

    def design(tol):
        tv._PROGRAMS.clear()  # a new process: the programs come from the cache folder
        return tv.design_tvlqr(P, plan, rate_hz=1000.0, tolerances=tol)

    tols = (tv.Tolerances(), tv.Tolerances(disturbance_std=3e-5))
    first = [design(t) for t in tols]
    built = cache["export"]
    assert built == 3  # one linearisation (same rate) and the gains of each Tolerances
    again = [design(t) for t in tols]
    assert cache["export"] == built
    monkeypatch.setenv(E.ENV_SWITCH, "0")
    plain = [design(t) for t in tols]
    for a, b, c in zip(first, again, plain):
        for name in ("K", "Ki", "L", "Ld", "A", "B"):
            assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))
            np.testing.assert_allclose(np.asarray(getattr(a, name)), np.asarray(getattr(c, name)), rtol=1e-12,
                                       atol=1e-12 * np.abs(np.asarray(getattr(c, name))).max())
    assert not np.asarray(first[0].Ld).any() and np.asarray(first[1].Ld).any()
    tv._PROGRAMS.clear()  # leave no program bound to this test's folder or switch
