"""Workspace files: streaming Algorithm 1 to HDF5 (resumable), reading, saving and merging shards."""

from __future__ import annotations

import json
import os

import h5py
import numpy as np

from ..model import Params
from ..workspace import (
    COUNT_KEYS, DEFAULT_CHUNK_POINTS, ROW_FIELDS, Grid, Workspace, WorkspaceError, check_settings, run,
)
from ._files import (
    FileError, atomic_h5, check_readable, check_writable, finalize, now_iso, open_partial, params_of, params_of_json, partial_path,
    same_file, write_header,
)

EQUILIBRIA_FIELDS = ROW_FIELDS
"""Datasets of ``/equilibria``: one row per feasible equilibrium (``dejax.workspace.ROW_FIELDS``)."""


def create_equilibria(f: h5py.File) -> h5py.Group:
    """Empty, extendable ``/equilibria`` datasets."""
    g = f.require_group("equilibria")
    for name, (tail, dtype) in EQUILIBRIA_FIELDS.items():
        if name not in g:
            g.create_dataset(name, shape=(0, *tail), maxshape=(None, *tail), dtype=dtype,
                             chunks=(4096, *tail))
    return g


def append_rows(g: h5py.Group, rows: dict[str, np.ndarray]) -> None:
    """Append rows to every ``/equilibria`` dataset (all of equal length)."""
    n = len(next(iter(rows.values())))
    if n == 0:
        return
    for name in EQUILIBRIA_FIELDS:
        ds = g[name]
        start = ds.shape[0]
        ds.resize(start + n, axis=0)
        ds[start:] = rows[name]


def truncate_rows(g: h5py.Group, n: int) -> None:
    """Drop rows past ``n`` (after an interruption mid-chunk)."""
    for name in EQUILIBRIA_FIELDS:
        g[name].resize(n, axis=0)


class H5Sink:
    """A ``dejax.workspace.Sink`` that streams rows into an open HDF5 file, with a resume record.

    Args:
        f: the partial file, open for writing.
        params: the robot (checked against the file on resume).
        resume: continue the file's rows from its progress record.
        name: the file's name in messages.
    """

    def __init__(self, f: h5py.File, params: Params, resume: bool, name: str):
        self.f, self.params, self.resume, self.name = f, params, resume, name

    def start(self, settings: dict) -> dict | None:
        f = self.f
        if self.resume:
            mismatch = [k for k, v in settings.items() if str(f.attrs.get(k)) != str(v)]
            if f.attrs.get("params") != self.params.to_json():
                mismatch.append("params")
            if mismatch or "progress" not in f.attrs:
                raise WorkspaceError(f"cannot resume {self.name!r}: it was made with other settings "
                                     f"({', '.join(mismatch) or 'no progress record'}); drop --resume to start "
                                     "over")
            state = json.loads(f.attrs["progress"])
            truncate_rows(f["equilibria"], state["rows"])
            return state
        write_header(f, self.params, **settings)
        create_equilibria(f)
        return None

    def append(self, rows: dict[str, np.ndarray], state: dict) -> None:
        append_rows(self.f["equilibria"], rows)
        self.f.attrs["progress"] = json.dumps(state)
        self.f.flush()

    def grid_index(self, level: int) -> np.ndarray:
        g = self.f["equilibria"]
        return g["grid_index"][()][g["level"][()] == level]

    def finish(self, counts: dict) -> None:
        if "progress" in self.f.attrs:
            del self.f.attrs["progress"]
        self.f.attrs["counts"] = json.dumps(counts)
        self.f.attrs["complete"] = True
        self.f.attrs["created"] = now_iso()


def stream_workspace(path: str | os.PathLike, params: Params, grid: Grid | None = None, *, levels: int = 0,
                     shard: tuple[int, int] = (0, 1), resume: bool = False,
                     chunk_points: int = DEFAULT_CHUNK_POINTS, quiet: bool = True,
                     stop_after_chunks: int | None = None, inputs=()) -> dict:
    """Algorithm 1 streamed to an HDF5 file chunk by chunk: bounded memory, resumable.

    The file is written as ``PATH.partial`` and renamed when complete, so an interrupted run leaves
    no file under ``path``, and ``resume=True`` continues the partial file from its last chunk.

    Args:
        path: the workspace file to write.
        params, grid, levels, shard, chunk_points, quiet: as ``dejax.compute_workspace``.
        resume: continue ``PATH.partial`` from its last finished chunk.
        stop_after_chunks: stop after this many chunks, leaving the partial file (tests resumption).
        inputs: the files the caller read (a parameter file), which ``path`` must not be.

    Returns:
        The counts (dict); ``counts['complete']`` is False if stopped early.

    Raises:
        WorkspaceError: bad settings (a grid too large for memory included), or a partial file that
            cannot be resumed.
        FileError: an output path that cannot be written, that is an input, or whose partial file is
            locked by a running job.
    """
    grid = Grid() if grid is None else grid
    check_settings(grid, levels, shard, chunk_points)
    out = check_writable(path, inputs)
    tmp = partial_path(out)
    resume = resume and tmp.exists()
    try:
        f = open_partial(out, "a" if resume else "w")
    except FileError as exc:
        if resume and "locked" not in str(exc):
            raise WorkspaceError(f"cannot resume: partial file {str(tmp)!r} is unreadable (killed mid-write?); "
                                 "delete it and start again") from None
        raise
    try:
        counts = run(params, grid, H5Sink(f, params, resume, str(tmp)), levels=levels, shard=shard,
                     chunk_points=chunk_points, quiet=quiet, stop_after_chunks=stop_after_chunks)
    finally:
        f.close()
    if counts["complete"]:
        finalize(out)
    return counts


def _write_workspace(f: h5py.File, ws: Workspace) -> None:
    write_header(f, ws.params, grid=ws.grid.to_json(), refine=int(ws.levels), shard=json.dumps(list(ws.shard)),
                 chunk_lines=int(ws.chunk_lines))
    append_rows(create_equilibria(f), dict(ws.rows))
    f.attrs["counts"] = json.dumps(dict(ws.counts))
    f.attrs["complete"] = True


def save_workspace(path: str | os.PathLike, ws: Workspace, inputs=()) -> None:
    """Write a ``Workspace`` to HDF5, atomically (``dejax.Workspace.save``).

    ``inputs``: the files the caller read, which ``path`` must not be (``check_writable``).
    """
    atomic_h5(path, lambda f: _write_workspace(f, ws), inputs)


def load_workspace(path: str | os.PathLike, *, params: Params | None = None) -> Workspace:
    """Read a workspace file.

    Args:
        path: an HDF5 file written by ``dejax workspace``, ``stream_workspace`` or ``Workspace.save``.
        params: when given, the file's parameters must equal these.

    Returns:
        The ``Workspace`` (a shard file reads as one, with ``complete`` False).

    Raises:
        FileError: missing, not a regular file, unreadable, not a workspace, an interrupted run (a
            ``progress`` record) or a file without the ``complete`` marker, or other parameters.
    """
    path = check_readable(path, "workspace file")
    try:
        f = h5py.File(path, "r")
    except BlockingIOError:
        raise FileError(f"workspace file {str(path)!r} is locked: a running job is writing it") from None
    except OSError:
        raise FileError(f"workspace file {str(path)!r} is not a readable HDF5 file (corrupt or truncated?)") from None
    with f:
        if "equilibria" not in f:
            raise FileError(f"{str(path)!r} is not a dejax workspace file (no /equilibria group)")
        try:
            rows = {name: f["equilibria"][name][()] for name in EQUILIBRIA_FIELDS}
        except (KeyError, OSError) as exc:
            raise FileError(f"workspace file {str(path)!r} is incomplete or corrupt ({exc})") from None
        ws_params = params_of(f, f"workspace file {str(path)!r}")
        attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f.attrs.items()}
    if "progress" in attrs or not attrs.get("complete", False):
        why = "an interrupted run" if "progress" in attrs else "not marked complete (killed before it finished?)"
        raise FileError(f"workspace file {str(path)!r} is {why}; finish it with '{resume_command(path, attrs)}'")
    try:
        grid = Grid(**json.loads(attrs.get("grid", "{}")))
        shard = tuple(json.loads(attrs.get("shard", "[0, 1]")))
        counts = json.loads(attrs.get("counts", "{}"))
    except (TypeError, ValueError) as exc:
        raise FileError(f"workspace file {str(path)!r} has unreadable settings ({exc})") from None
    if params is not None and ws_params != params:
        diff = sorted(k for k, v in params.to_dict().items() if ws_params.to_dict()[k] != v)
        raise FileError(
            f"workspace file {str(path)!r} was made with other parameters than those requested "
            f"(differs in: {', '.join(diff)}); rebuild it with 'dejax workspace --params ...'")
    return Workspace(rows=rows, params=ws_params, grid=grid, levels=int(attrs.get("refine", 0)), shard=shard,
                     counts=counts, chunk_lines=int(attrs.get("chunk_lines", 0)))


def resume_command(path, attrs) -> str:
    """The ``dejax workspace ... --resume`` command line that finishes a partial file's run."""
    name = str(path).removesuffix(".partial")
    words = ["dejax", "workspace", "--out", name]
    try:
        g = json.loads(attrs.get("grid", "{}"))
        words += ["--grid", str(g["n1"]), str(g["n2"]), str(g["na"]), "--stretch", f"{g['lam_lo']:g}",
                  f"{g['lam_hi']:g}", "--alpha", f"{g['alpha_lo_deg']:g}", f"{g['alpha_hi_deg']:g}"]
        if int(attrs.get("refine", 0)):
            words += ["--levels", str(int(attrs["refine"]))]
        i, n = json.loads(attrs.get("shard", "[0, 1]"))
        if n > 1:
            words += ["--shard", f"{i}/{n}"]
    except (TypeError, ValueError, KeyError):
        words += ["..."]
    return " ".join(words + ["--params", "P.json", "--resume"] if attrs.get("params") != Params().to_json()
                    else words + ["--resume"])


def merge_workspaces(paths, out) -> dict:
    """Merge the shard files of one cluster job into a single workspace file.

    The shards must share parameters, grid, levels, chunking and shard count, and cover every
    shard index exactly once. The result equals (dataset by dataset) the file of a
    single-process run.

    Returns:
        The merged counts.

    Raises:
        WorkspaceError: shards that do not partition one grid the same way (other shard counts, an
            index missing or twice, other parameters, grid, levels or chunking), or an unfinished shard.
        FileError: an output path that cannot be written or that is one of the shards; a shard
            that is missing, not a regular file or not a workspace.
    """
    paths = [str(p) for p in paths]
    if not paths:
        raise WorkspaceError("no shard files given")
    out = check_writable(out, paths)
    for k, path in enumerate(paths):
        check_readable(path, "shard file")
        for other in paths[:k]:
            if same_file(path, other):
                raise WorkspaceError(f"shard file {path!r} is given twice (as {other!r}); give each shard once")
    metas, parts = [], []
    for path in paths:
        try:
            with h5py.File(path, "r") as f:
                metas.append({k: f.attrs.get(k) for k in ("params", "grid", "refine", "shard", "chunk_lines",
                                                           "counts", "complete", "progress")})
                parts.append({name: f["equilibria"][name][()] for name in EQUILIBRIA_FIELDS})
        except (OSError, KeyError):
            raise WorkspaceError(f"shard file {path!r} is unreadable or not a workspace") from None
    first = metas[0]
    for path, m in zip(paths, metas):
        if m["progress"] is not None or not m["complete"] or m["counts"] is None:
            raise WorkspaceError(f"shard file {path!r} is an unfinished run; finish it with "
                                 f"'{resume_command(path, m)}' before merging")
        for key in ("params", "grid", "refine", "chunk_lines"):
            if m[key] != first[key]:
                raise WorkspaceError(f"shard file {path!r} differs from {paths[0]!r} in {key}; merge the shards "
                                     "of one job")
    try:
        specs = [tuple(int(x) for x in json.loads(m["shard"])) for m in metas]
        if any(len(sp) != 2 for sp in specs):
            raise ValueError
    except (TypeError, ValueError):
        raise WorkspaceError("a shard file has no readable 'shard' attribute [i, n]") from None
    counts_n = sorted({n for _, n in specs})
    if len(counts_n) != 1:
        raise WorkspaceError(f"the shard files come from jobs of different shard counts {counts_n}; merge the "
                             "shards of one job")
    n = counts_n[0]
    shards = sorted(i for i, _ in specs)
    if shards != list(range(n)):
        raise WorkspaceError(f"shards present {shards} do not cover 0..{n - 1} exactly once")
    rows = {name: np.concatenate([pt[name] for pt in parts]) for name in EQUILIBRIA_FIELDS}
    gi = rows["grid_index"]
    order = np.lexsort((gi[:, 2], gi[:, 1], gi[:, 0]))
    rows = {k: v[order] for k, v in rows.items()}
    counts = dict.fromkeys(COUNT_KEYS, 0)
    for m in metas:
        for k, v in json.loads(m["counts"]).items():
            counts[k] += v
    ws = Workspace(rows=rows, params=params_of_json(first["params"]), grid=Grid(**json.loads(first["grid"])),
                   levels=int(first["refine"]), shard=(0, 1), counts=counts, chunk_lines=int(first["chunk_lines"]))
    save_workspace(out, ws, paths)
    return counts
