"""Result tables: tidy Parquet files plus a JSON sidecar, written atomically.

An output folder holds ``timeseries.parquet`` (one row per run and sample),
``summary.parquet`` (one row per run) and ``meta.json`` (one entry per
invocation: command line, parameters, versions). New runs are merged in; a run
with an existing ``run_id`` replaces the old rows.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import pandas as pd

TIMESERIES = "timeseries.parquet"
SUMMARY = "summary.parquet"
META = "meta.json"


def _atomic(path: Path, write) -> None:
    """Call write(tmp_path), then rename over path: readers never see half a file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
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


def _merge(path: Path, new: pd.DataFrame) -> pd.DataFrame:
    if not path.exists():
        return new
    old = pd.read_parquet(path)
    old = old[~old["run_id"].isin(new["run_id"].unique())]
    return pd.concat([old, new], ignore_index=True)


def append_run(out: Path, rows: list[dict], summary: dict) -> None:
    """Merge one run's rows and summary into the tables in ``out``."""
    ts = _merge(out / TIMESERIES, pd.DataFrame(rows))
    sm = _merge(out / SUMMARY, pd.DataFrame([summary]))
    _atomic(out / TIMESERIES, lambda p: ts.to_parquet(p, index=False))
    _atomic(out / SUMMARY, lambda p: sm.to_parquet(p, index=False))


def append_meta(out: Path, entry: dict) -> None:
    path = out / META
    meta = json.loads(path.read_text()) if path.exists() else {"invocations": []}
    meta["invocations"].append(entry)
    _atomic(path, lambda p: Path(p).write_text(json.dumps(meta, indent=2, default=str) + "\n"))


def load(out: Path) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """(timeseries, summary, meta) of a results folder."""
    out = Path(out)
    meta = json.loads((out / META).read_text()) if (out / META).exists() else {}
    return pd.read_parquet(out / TIMESERIES), pd.read_parquet(out / SUMMARY), meta
