"""Atomic table writes: an interrupted write never leaves half a file."""
import pandas as pd
import pytest

from shiftbench import results

import command


def test_failed_write_keeps_previous_tables(tmp_path, monkeypatch):
    results.append_run(tmp_path, [{"run_id": "a", "t": 0.0}], {"run_id": "a", "status": "completed"})
    before = pd.read_parquet(tmp_path / results.SUMMARY)

    def explode(self, path, **kwargs):
        with open(path, "wb") as fh:
            fh.write(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(pd.DataFrame, "to_parquet", explode)
    with pytest.raises(KeyboardInterrupt):
        results.append_run(tmp_path, [{"run_id": "b", "t": 0.0}], {"run_id": "b"})
    monkeypatch.undo()
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / results.SUMMARY), before)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", results.SUMMARY, results.TIMESERIES]


def test_rerun_with_same_id_replaces_rows(tmp_path):
    results.append_run(tmp_path, [{"run_id": "a", "t": 0.0}, {"run_id": "a", "t": 1.0}],
                       {"run_id": "a", "wall_s": 1.0})
    results.append_run(tmp_path, [{"run_id": "a", "t": 0.0}], {"run_id": "a", "wall_s": 2.0})
    ts, sm, _ = results.load(tmp_path)
    assert len(ts) == 1 and sm.wall_s.tolist() == [2.0]


def _run(out, t_end, crash=None):
    import os
    env = {**os.environ, **({"SHIFTBENCH_CRASH_AT": crash} if crash else {})}
    return command.shiftbench(
        "run", "oscillating_droplet", "--shifter", "no_shifting", "--dx", "0.1", "--t-end",
        t_end, "--sample-dt", "0.02", "--threads", "1", "--output", out, "--quiet",
        timeout=300, env=env)


def test_killed_between_the_two_tables_reads_as_old_or_new(tmp_path):
    """SIGKILL at the worst instants: after the time series is written and before the
    summary (the commit), and just after the commit. A reader sees one whole run."""
    first = _run(tmp_path, 0.1)
    assert first.returncode == 0, first.stderr
    ts0, sm0, _ = results.load(tmp_path)
    old_attempt = sm0.attempt.item()
    # the same run again, killed before its summary: the old run stays, whole
    killed = _run(tmp_path, 0.1, crash="after_timeseries")
    assert killed.returncode == -9
    ts, sm, _ = results.load(tmp_path)
    assert sm.attempt.tolist() == [old_attempt] and (ts.attempt == old_attempt).all()
    pd.testing.assert_frame_equal(ts, ts0)
    # a new run killed before its summary leaves nothing a reader sees
    assert _run(tmp_path, 0.06, crash="after_timeseries").returncode == -9
    ts, sm, _ = results.load(tmp_path)
    assert len(sm) == 1 and set(ts.run_id) == set(sm.run_id)
    # killed just after the commit: the new attempt, whole, and the report agrees
    assert _run(tmp_path, 0.1, crash="after_summary").returncode == -9
    ts, sm, _ = results.load(tmp_path)
    new_attempt = sm.attempt.item()
    assert new_attempt != old_attempt and (ts.attempt == new_attempt).all() and len(ts) == len(ts0)
    from shiftbench.cli import main
    assert main(["report", str(tmp_path)]) == 0
    # the next write drops the rows nothing names any more
    assert _run(tmp_path, 0.06).returncode == 0
    raw = pd.read_parquet(tmp_path / results.TIMESERIES)
    assert set(raw.attempt) == set(pd.read_parquet(tmp_path / results.SUMMARY).attempt)
