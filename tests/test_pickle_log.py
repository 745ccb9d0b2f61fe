"""The append-only checkpoint files (``estimation.pickle_log``): a kill's cut tail is dropped,
and both users (the evaluation cache, the multi-start ledger) append after the last whole
record."""

from __future__ import annotations

import pickle

import numpy as np

from estimation.optimiser import EvaluationCache
from estimation.pickle_log import read_records
from estimation.residuals import Evaluation


def _write(path, records) -> list[int]:
    """Pickle ``records`` one after the other; the offset after each."""
    ends = []
    with path.open("wb") as f:
        for r in records:
            pickle.dump(r, f)
            ends.append(f.tell())
    return ends


def test_a_cut_last_record_is_dropped_and_the_end_is_after_the_last_whole_one(tmp_path):
    path = tmp_path / "log"
    ends = _write(path, [(1, "a", 0.5), (2, "b", 1.5), (3, "c", 2.5)])
    with path.open("r+b") as f:
        f.truncate(ends[2] - 3)  # killed while writing the third record
    records, good_end = read_records(path, 3)
    assert records == [(1, "a", 0.5), (2, "b", 1.5)]
    assert good_end == ends[1]


def test_reading_stops_at_a_record_of_another_width_or_damaged_bytes(tmp_path):
    path = tmp_path / "log"
    ends = _write(path, [(1, 2, 3), (4, 5), (6, 7, 8)])
    assert read_records(path, 3) == ([(1, 2, 3)], ends[0])
    path.write_bytes(b"\x00garbage")
    assert read_records(path, 3) == ([], 0)
    assert read_records(tmp_path / "missing", 3) == ([], 0)


def test_the_cache_appends_after_a_cut_tail_and_reads_every_vector_back(tmp_path):
    path = tmp_path / "fit.evals"
    cache = EvaluationCache(path)
    for k in range(3):
        cache.put(np.array([float(k)]), Evaluation(np.full(4, k + 0.25), None))
    cache.close()
    size = path.stat().st_size
    with path.open("r+b") as f:
        f.truncate(size - 5)  # the third vector cut short
    cache = EvaluationCache(path)
    assert cache.loaded == 2 and cache.get(np.array([2.0])) is None
    cache.put(np.array([2.0]), Evaluation(np.full(4, 9.0), "battery empty"))
    cache.close()
    again = EvaluationCache(path)
    assert again.loaded == 3
    assert again.get(np.array([1.0])).r.tolist() == [1.25] * 4
    assert again.get(np.array([2.0])).error == "battery empty"
    again.close()
