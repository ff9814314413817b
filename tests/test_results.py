"""Atomic table writes: an interrupted write never leaves half a file."""
import pandas as pd
import pytest

from shiftbench import results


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
