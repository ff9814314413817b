"""Result tables: tidy Parquet files plus a JSON sidecar, written atomically.

An output folder holds ``timeseries.parquet`` (one row per run and sample),
``summary.parquet`` (one row per run) and ``meta.json`` (one entry per
invocation: command line, parameters, versions). New runs are merged in; a run
with an existing ``run_id`` replaces the old rows.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

TIMESERIES = "timeseries.parquet"
SUMMARY = "summary.parquet"
META = "meta.json"
SNAPSHOTS = "snapshots"
_UMASK = os.umask(0)
os.umask(_UMASK)


def _atomic(path: Path, write) -> None:
    """Call write(tmp_path), then rename over path: readers never see half a file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def check_writable(out: Path) -> None:
    """Create out if needed and prove a file can be written there (raises OSError)."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=out, prefix=".probe."):
        pass


def _merge(path: Path, new: pd.DataFrame, run_id: str) -> pd.DataFrame:
    """Existing rows minus those of run_id, plus new."""
    old = pd.read_parquet(path) if path.exists() else pd.DataFrame()
    if "run_id" not in old.columns:
        return new
    old = old[old["run_id"] != run_id]
    return pd.concat([old, new], ignore_index=True) if len(new) else old


@contextlib.contextmanager
def _locked(out: Path):
    """Exclusive lock on the folder's tables, so concurrent runs into one folder merge safely."""
    with open(out / ".lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def append_run(out: Path, rows: list[dict], summary: dict) -> None:
    """Merge one run's rows and summary into the tables in ``out``."""
    with _locked(out):
        run_id = summary["run_id"]
        ts = _merge(out / TIMESERIES, pd.DataFrame(rows), run_id)
        sm = _merge(out / SUMMARY, pd.DataFrame([summary]), run_id)
        if len(ts.columns):  # a run that failed before its first sample has no rows
            _atomic(out / TIMESERIES, lambda p: ts.to_parquet(p, index=False))
        _atomic(out / SUMMARY, lambda p: sm.to_parquet(p, index=False))


def write_snapshots(out: Path, run_id: str, arrays: dict) -> None:
    """``snapshots/<run_id>.npz``: particle positions and masks at the case's instants."""
    if not arrays:
        return
    folder = out / SNAPSHOTS
    folder.mkdir(exist_ok=True)
    _atomic(folder / f"{run_id}.npz", lambda p: np.savez_compressed(open(p, "wb"), **arrays))


def load_snapshot(out: Path, run_id: str, t: float) -> dict | None:
    path = Path(out) / SNAPSHOTS / f"{run_id}.npz"
    if not path.exists():
        return None
    with np.load(path) as z:
        prefix = f"t{t:g}/"
        found = {k[len(prefix):]: z[k] for k in z.files if k.startswith(prefix)}
    return found or None


def append_meta(out: Path, entry: dict) -> None:
    path = out / META
    with _locked(out):
        meta = json.loads(path.read_text()) if path.exists() else {"invocations": []}
        meta["invocations"].append(entry)
        _atomic(path, lambda p: Path(p).write_text(json.dumps(meta, indent=2, default=str) + "\n"))


def completed_run_ids(out: Path) -> set[str]:
    """run_ids with status 'completed' in the folder's summary (empty if there is none)."""
    path = Path(out) / SUMMARY
    if not path.exists():
        return set()
    sm = pd.read_parquet(path, columns=["run_id", "status"])
    return set(sm.loc[sm["status"] == "completed", "run_id"])


def load(out: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """(timeseries, summary, meta) of a results folder."""
    out = Path(out)
    meta = json.loads((out / META).read_text()) if (out / META).exists() else {}
    ts = (pd.read_parquet(out / TIMESERIES) if (out / TIMESERIES).exists()
          else pd.DataFrame(columns=["run_id", "t"]))
    return ts, pd.read_parquet(out / SUMMARY), meta
