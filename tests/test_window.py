"""Cranking-window isolation on synthetic test-cell records with a known start and end."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from cranking_synth import SynthSpec, SynthTruth, make_cranking

from estimation import (
    CrankingRecord,
    DataError,
    WindowOptions,
    cut_cranking,
    find_cranking_window,
    load_record,
    save_record,
)

TOLERANCE = 0.001
"""Accuracy target for start and end [s]: the module promises about 1 ms at 5 kHz (5 samples;
measured worst on the realistic records: onset 0.7, end 2.4 samples)."""


def realistic(seed: int, **overrides: object) -> SynthSpec:
    """A cranking drawn from the ranges of MODEL.md §4 and the thesis's Figure 2.8."""
    rng = np.random.default_rng(1000 + seed)
    fields: dict[str, object] = {
        "seed": seed,
        "I_peak": rng.uniform(1500.0, 1800.0),
        "I_plateau": rng.uniform(400.0, 600.0),
        "rpm_crank": rng.uniform(150.0, 250.0),
        "rpm_run": rng.uniform(600.0, 900.0),
        "t_pre": rng.uniform(0.05, 0.5),
        "t_crank": rng.uniform(0.8, 3.0),
        "tau_ignition": rng.uniform(0.08, 0.2),
        "ripple_I": rng.uniform(0.1, 0.25),
        "ripple_rpm": rng.uniform(0.06, 0.15),
        "T_amb_C": rng.uniform(-25.0, 35.0),
    }
    fields.update(overrides)
    return SynthSpec(**fields)  # type: ignore[arg-type]


def errors(rec: CrankingRecord, truth: SynthTruth, **kwargs: object) -> tuple[float, float, str]:
    window = find_cranking_window(rec, **kwargs)  # type: ignore[arg-type]
    return window.t_onset - truth.t_start, window.t_end - truth.t_end, window.reason


@pytest.mark.parametrize("outcome", ["ignition", "failed", "none"])
@pytest.mark.parametrize("seed", range(8))
def test_realistic_records_within_10_ms(outcome: str, seed: int) -> None:
    rec, truth = make_cranking(realistic(seed, outcome=outcome))
    start, end, reason = errors(rec, truth)
    assert reason == truth.reason
    assert abs(start) <= TOLERANCE
    assert abs(end) <= TOLERANCE


def test_no_ignition_ends_with_the_record() -> None:
    rec, truth = make_cranking(realistic(1, outcome="none"))
    window = find_cranking_window(rec)
    assert window.reason == "end of record"
    assert window.t_end == rec.t[-1] and window.i_end == len(rec) - 1
    assert abs(window.t_onset - truth.t_start) <= TOLERANCE


def test_failed_start_is_a_current_collapse() -> None:
    rec, truth = make_cranking(realistic(2, outcome="failed"))
    window = find_cranking_window(rec)
    assert window.reason == "current collapse"
    assert abs(window.t_end - truth.t_end) <= TOLERANCE
    assert rec.rpm[-1] < 5.0  # the engine coasted back to standstill


def test_ignition_marked_by_speed_alone() -> None:
    """The starter stays engaged 0.3 s after ignition: only the speed jump marks the end."""
    rec, truth = make_cranking(SynthSpec(release_delay=0.3, seed=4))
    window = find_cranking_window(rec)
    assert window.reason == "ignition"
    assert abs(window.t_end - truth.t_end) <= TOLERANCE
    assert window.omega_crank * 60.0 / (2.0 * np.pi) == pytest.approx(200.0, rel=0.1)


@pytest.mark.parametrize("outcome", ["ignition", "failed"])
def test_spikes_before_the_crank_are_ignored(outcome: str) -> None:
    spikes = ((0.05, "I", 2500.0), (0.1, "rpm", 900.0), (0.12, "I", -800.0), (0.2, "rpm", 700.0))
    rec, truth = make_cranking(SynthSpec(t_pre=0.3, spikes=spikes, outcome=outcome, seed=6))
    assert rec.I.max() > 2000.0  # the spike is larger than the inrush
    start, end, reason = errors(rec, truth)
    assert reason == truth.reason
    assert abs(start) <= TOLERANCE and abs(end) <= TOLERANCE


@pytest.mark.parametrize("outcome", ["ignition", "none"])
def test_crank_at_the_first_sample(outcome: str) -> None:
    rec, truth = make_cranking(SynthSpec(t_pre=0.0, outcome=outcome, seed=7))
    window = find_cranking_window(rec)
    assert not window.clipped
    assert window.i_start == 0
    assert abs(window.t_onset - truth.t_start) <= TOLERANCE
    assert abs(window.t_end - truth.t_end) <= TOLERANCE
    assert window.reason == truth.reason


def test_record_starting_mid_crank_is_clipped() -> None:
    rec, truth = make_cranking(SynthSpec(seed=8))
    late = rec.slice(truth.t_start + 0.05, None)
    window = find_cranking_window(late)
    assert window.clipped and window.t_onset == late.t[0]
    assert abs(window.t_end - truth.t_end) <= TOLERANCE


@pytest.mark.parametrize(
    ("factor", "antialias", "tolerance"),
    [
        (5, True, 2.0 / 1000.0 + 1e-9),  # 1 kHz: within two sample intervals
        (10, True, 2.0 / 500.0 + 1e-9),  # 500 Hz
        (10, False, 2.0 / 500.0 + 1e-9),
        (50, False, 1.5 / 100.0),  # 100 Hz: within 1.5 sample intervals
        (1000, False, 1.0 / 5.0),  # the thesis's 5 Hz logger: within one sample interval
    ],
)
def test_decimated_records(factor: int, antialias: bool, tolerance: float) -> None:
    for seed in range(4):
        spec = realistic(seed, t_pre=1.0 + 0.13 * seed, t_crank=2.5, t_post=2.0)
        rec, truth = make_cranking(spec)
        start, end, reason = errors(rec.decimate(factor, antialias=antialias), truth)
        assert reason == truth.reason
        assert abs(start) <= tolerance and abs(end) <= tolerance


def test_pre_roll_and_cut(tmp_path: Path) -> None:
    rec, truth = make_cranking(SynthSpec(t_pre=0.4, seed=9))
    window = find_cranking_window(rec, pre_roll=0.1)
    assert window.t_start == pytest.approx(window.t_onset - 0.1)
    assert rec.t[window.i_start] >= window.t_start > rec.t[window.i_start - 1]
    assert find_cranking_window(rec, pre_roll=10.0).t_start == rec.t[0]
    cut = cut_cranking(rec, window)
    assert len(cut) == window.i_end - window.i_start + 1
    assert cut.t[0] == rec.t[window.i_start] and cut.t[-1] == rec.t[window.i_end]
    assert cut.meta.extra["window_reason"] == "ignition"
    assert "window_reason" not in rec.meta.extra
    save_record(cut, tmp_path / "cut.csv")
    assert load_record(tmp_path / "cut.csv").meta.extra == cut.meta.extra
    # The cut is itself a record whose cranking runs to its end.
    assert find_cranking_window(cut_cranking(rec)).t_end == pytest.approx(
        truth.t_end, abs=TOLERANCE
    )


def test_window_moves_with_the_time_axis_and_ignores_the_current_offset() -> None:
    """Shifting the clock by 10 s moves the window by exactly 10 s (same samples); a constant
    current offset (a sensor zero error) moves the baseline by the offset and nothing else."""
    rec, truth = make_cranking(realistic(3))
    w = find_cranking_window(rec)
    later = find_cranking_window(CrankingRecord(rec.t + 10.0, rec.I, rec.U_b, rec.omega))
    assert (later.i_start, later.i_end, later.reason) == (w.i_start, w.i_end, w.reason)
    assert later.t_onset == pytest.approx(w.t_onset + 10.0, abs=1e-9)
    assert later.t_end == pytest.approx(w.t_end + 10.0, abs=1e-9)
    offset = find_cranking_window(CrankingRecord(rec.t, rec.I + 25.0, rec.U_b, rec.omega))
    assert (offset.i_start, offset.i_end) == (w.i_start, w.i_end)
    assert offset.I_baseline == pytest.approx(w.I_baseline + 25.0, abs=1e-9)
    assert abs(w.t_onset - truth.t_start) <= TOLERANCE


@pytest.mark.parametrize("length", [99, 100])
def test_min_crank_is_a_length_in_samples(length: int) -> None:
    """``min_crank`` = 20 ms = 100 samples at 5 kHz: a clean 1500 A pulse of exactly 100
    samples is a cranking, one of 99 samples is not (the run length is counted inclusively)."""
    fs = 5000.0
    t = np.arange(2000) / fs
    I = np.zeros(t.size)
    I[500 : 500 + length] = 1500.0
    rec = CrankingRecord(t, I, 25.0 - 0.005 * I, np.zeros(t.size))
    if length < 100:
        with pytest.raises(DataError, match=r"for less than 0\.02 s"):
            find_cranking_window(rec)
    else:
        w = find_cranking_window(rec)
        assert w.t_onset == pytest.approx(t[499], abs=1e-12)  # the last sample before the rise
        assert w.reason == "current collapse"
        # a clean step: its slope (fitted over slope_width = 4 ms) is half-steep from 2 ms before
        assert t[500 + length] - 0.002 <= w.t_end <= t[500 + length]


@pytest.mark.parametrize("length", [99, 100])
def test_collapse_needs_min_event_samples_below_the_level(length: int) -> None:
    """A dip below the collapse level lasting 99 samples (< min_event = 20 ms) does not end
    the crank; one of 100 samples does, at its first sample."""
    fs = 5000.0
    t = np.arange(5000) / fs
    I = np.zeros(t.size)
    I[500:4000] = 500.0
    I[500:600] = 1500.0  # inrush
    I[2000 : 2000 + length] = 50.0  # below 0.1·peak = 150 A
    rec = CrankingRecord(t, I, 25.0 - 0.005 * I, np.full(t.size, 20.0))
    w = find_cranking_window(rec)
    assert w.reason == "current collapse"
    expected = 2000 if length >= 100 else 4000
    assert t[expected] - 0.002 <= w.t_end <= t[expected], (w.t_end * fs, expected)


def test_idle_record_has_no_cranking() -> None:
    rng = np.random.default_rng(0)
    t = np.arange(5000) / 5000.0
    rec = CrankingRecord(t, 5.0 + rng.normal(0, 2.0, t.size), np.full(t.size, 25.4), 0.0 * t)
    with pytest.raises(DataError, match="no cranking found"):
        find_cranking_window(rec)


def test_options_tune_the_detector() -> None:
    """A stricter ignition threshold turns an ignition into a plain current collapse."""
    rec, truth = make_cranking(SynthSpec(seed=10))
    window = find_cranking_window(rec, options=WindowOptions(ignition_ratio=10.0))
    assert window.reason == "current collapse"
    assert abs(window.t_end - truth.t_end) <= TOLERANCE


def test_second_attempt_is_not_this_cranking() -> None:
    """A failed attempt, a pause, then a successful one: the window is the first attempt."""
    first, truth = make_cranking(SynthSpec(outcome="failed", t_post=1.0, seed=11))
    second, _ = make_cranking(SynthSpec(I_peak=1800.0, t_pre=0.3, seed=12))
    t = np.concatenate([first.t, first.t[-1] + 2e-4 + second.t])
    both = CrankingRecord(
        t,
        np.concatenate([first.I, second.I]),
        np.concatenate([first.U_b, second.U_b]),
        np.concatenate([first.omega, second.omega]),
    )
    window = find_cranking_window(both)
    assert window.reason == "current collapse"
    assert abs(window.t_onset - truth.t_start) <= TOLERANCE
    assert abs(window.t_end - truth.t_end) <= TOLERANCE
