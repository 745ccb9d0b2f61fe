"""Battery structure selection (estimation/structure.py) and model error (model_error.py).

The selection rules on tabulated candidates (no simulation), the misfit figures on signals
whose residuals are white or correlated by construction, and the DerSimonian–Laird
between-record variance against a hand computation.  The selection on records the thesis
structure made runs in tests/test_estimation_battery.py.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from estimation import model_error, stage_inputs, structure
from estimation.optimiser import FD_STEP
from estimation.space import ParameterSpace, free_parameter
from estimation.stage_inputs import BATTERY_FREE, StageOptions
from fmus.parameters import physical_defaults


def row(aic, held, failed=0, fit=99.0):
    return {
        "free": [],
        "records_fitted": 4,
        "records_failed": failed,
        "aic": aic,
        "fpe_mean": 1e-4,
        "fit_mean": fit,
        "held_out_fit_mean": held,
        "held_out_fit_min": held,
        "battery_empty": [],
    }


ORDER = ["thesis", "kinetic", "kinetic+E_m0"]


def test_thesis_kept_when_the_richer_structures_gain_less_than_the_margin() -> None:
    rows = {
        "thesis": row(-1000.0, 98.0),
        "kinetic": row(-1009.0, 98.1),
        "kinetic+E_m0": row(-995.0, 98.1),
    }
    chosen, why = structure.choose(rows, ORDER)
    assert chosen == "thesis"
    assert "kinetic +9" in why and "kinetic+E_m0 -5" in why
    # E_m0 free absorbing each record's voltage offset: a large AIC gain, no held-out gain
    rows["kinetic+E_m0"] = row(-1145.0, 97.7)
    assert structure.choose(rows, ORDER)[0] == "thesis"


def test_richer_structure_chosen_when_aic_and_held_out_fit_support_it() -> None:
    rows = {
        "thesis": row(-1000.0, 70.0),
        "kinetic": row(-5000.0, 98.0),
        "kinetic+E_m0": row(-5500.0, 98.9),
    }
    chosen, why = structure.choose(rows, ORDER)
    assert chosen == "kinetic+E_m0"
    assert why.startswith("AIC 500 below kinetic's")


def test_lower_aic_refused_without_held_out_gain_or_with_failed_records() -> None:
    rows = {
        "thesis": row(-1000.0, 98.0),
        "kinetic": row(-2000.0, 98.4),  # +0.4 points held out: not enough
        "kinetic+E_m0": row(-3000.0, 99.0, failed=1),
    }
    assert structure.choose(rows, ORDER)[0] == "thesis"
    rows["kinetic"] = row(-2000.0, 98.5)
    assert structure.choose(rows, ORDER)[0] == "kinetic"


def test_a_candidate_that_cannot_win_is_told_from_its_records_alone() -> None:
    """``cannot_win`` holds exactly choose's conditions that the records' own fits fix (AIC
    gain > AIC_MARGIN, no more failed records): where it names a reason, no held-out Fit
    makes ``choose`` pick the candidate; where it does not, a good enough one does."""
    current = row(-1000.0, 98.0)
    cases = [
        (row(-1009.9, None), "AIC gain +9.9 on the current choice, not more than 10"),
        (row(-995.0, None), "AIC gain -5 on"),
        (row(-3000.0, None, failed=1), "1 records failed against 0"),
        (row(None, None), "no record fitted"),
        (row(-1010.1, None), None),
    ]
    for new, reason in cases:
        why = structure.cannot_win(new, current)
        assert (why is None) == (reason is None) and (reason is None or reason in why), why
        for held in (0.0, 98.5, 100.0):
            rows = {"thesis": current, "kinetic": {**new, "held_out_fit_mean": held}}
            won = structure.choose(rows, ORDER[:2])[0] == "kinetic"
            assert won == (why is None and held >= 98.5), (new, held)
    # a stopped candidate's row (no held-out Fit) is never chosen, whatever its AIC says
    stopped = {**row(-5000.0, None), "stopped": "AIC gain +0 on the current choice"}
    assert structure.choose({"thesis": current, "kinetic": stopped}, ORDER[:2])[0] == "thesis"


def test_a_nested_candidate_starts_each_record_at_its_parents_optimum() -> None:
    """Under select, kinetic's records start from thesis's optimum of the same record (the
    shared parameters), with a local fit only; its own I_k0, A_k keep their start values."""

    values = {"Battery.K_E": 0.0071, "Battery.R_00": 0.0061, "Battery.tau_1": 30.0}
    parent = SimpleNamespace(outcomes={"crank_a": {"result": SimpleNamespace(values=values)}})
    base = StageOptions(stage="battery")
    kinetic = structure.candidate_options(base, structure.BY_NAME["kinetic"])
    opts, starts = structure.nested_options(kinetic, parent)
    assert opts.starts == 1 and base.starts > 1 and opts.extra_starts == kinetic.extra_starts
    assert opts.ftol == base.ftol  # to convergence, as the multi-start's refined fits
    assert starts == {"crank_a": values}
    assert structure.BY_NAME["kinetic"].nested_in == "thesis"
    assert structure.BY_NAME["kinetic+E_m0"].nested_in == "kinetic"
    assert structure.BY_NAME["thesis"].nested_in is None


def test_candidate_options_free_the_extra_parameters_and_set_the_switches() -> None:
    base = StageOptions(stage="battery", start={"Battery": {"R_00": 0.007}})
    opts = structure.candidate_options(base, structure.BY_NAME["kinetic+E_m0"])
    extra = ("Battery.I_k0", "Battery.A_k", "Battery.E_m0", "Battery.w_E", "Battery.gamma_k")
    assert opts.free == (*BATTERY_FREE, *extra)
    assert opts.start["Battery"] == {
        "R_00": 0.007,
        "charge_transfer": True,
        "tau_avg": structure.TAU_AVG,
        "I_k0": structure.KINETIC_START_I_K0,
        "w_E": 1.0,  # (B1′), (B12′) start at the thesis law, (B8′) held there: kinetic exactly
        "R_1f": 0.0,
        "gamma_k": 0.0,
    }
    assert opts.extra_starts == ()  # it starts from the kinetic optimum, the better basin
    kinetic = structure.candidate_options(base, structure.BY_NAME["kinetic"])
    assert kinetic.extra_starts == structure.KINETIC_OTHER_STARTS  # the curved basin too
    assert opts.joint and not base.joint  # its final set is the joint fit
    assert base.start == {"Battery": {"R_00": 0.007}}  # not changed in place
    thesis = structure.candidate_options(base, structure.BY_NAME["thesis"])
    assert thesis.free == BATTERY_FREE and thesis.extra_starts == ()
    # a start set from a richer calibration cannot leak its laws into the simpler candidates
    richer = replace(base, start={"Battery": {"w_E": 0.0, "R_1f": 0.002, "gamma_k": 1.4}})
    for name in ("thesis", "kinetic"):
        start = structure.candidate_options(richer, structure.BY_NAME[name]).start["Battery"]
        assert (start["w_E"], start["R_1f"], start["gamma_k"]) == (1.0, 0.0, 0.0), name
    assert not thesis.joint  # the thesis's (4.1) combination, unless --joint asks
    assert structure.candidate_options(replace(base, joint=True), structure.BY_NAME["thesis"]).joint
    assert structure.structure_names("select") == ORDER
    with pytest.raises(ValueError, match="--structure 'nope'"):
        structure.structure_names("nope")


def write_signals(path: Path, residual: np.ndarray, noise: np.ndarray) -> None:
    """500 samples at 1 kHz: 100 at rest (24 V + noise), then a 'crank' of 20 V; the simulated
    signal is the measured one minus ``residual``."""
    t = np.arange(residual.size) * 1e-3
    y = np.where(t < 0.1, 24.0, 20.0) + noise
    np.savetxt(
        path,
        np.column_stack([t, y, y - residual, y]),
        delimiter=",",
        header="time [s],measured U_b [V],simulated U_b [V],start U_b [V]",
        comments="",
        fmt="%.10g",
    )


def test_white_residual_at_the_noise_level_is_no_misfit(tmp_path) -> None:
    rng = np.random.default_rng(1)
    noise = 0.02 * rng.standard_normal(500)
    write_signals(tmp_path / "a.csv", noise, noise)  # the model is exact: residual = noise
    f = model_error.record_misfit(tmp_path / "a.csv", 0.1)
    assert f["noise_sigma_V"] == pytest.approx(0.02, rel=0.2)
    assert f["residual_rms_V"] == pytest.approx(0.02, rel=0.1)
    assert abs(f["rho1"]) < 3 / math.sqrt(500)
    assert not f["misfit"] and f["reasons"] == []
    # the noise floor: 100·(1 − σ·√N/‖y − ȳ‖), ‖y − ȳ‖ ≈ √(500·(0.2·0.8·16 + σ²))
    spread = math.sqrt(500 * (0.16 * 16 + 0.02**2))
    assert f["noise_floor_fit_percent"] == pytest.approx(
        100 * (1 - 0.02 * math.sqrt(500) / spread), abs=0.3
    )


def test_a_slow_systematic_residual_is_a_misfit(tmp_path) -> None:
    rng = np.random.default_rng(2)
    noise = 0.01 * rng.standard_normal(500)
    slow = 0.05 * np.sin(np.linspace(0, 3, 500))  # what a wrong structure leaves
    write_signals(tmp_path / "b.csv", slow + noise, noise)
    f = model_error.record_misfit(tmp_path / "b.csv", 0.1)
    assert f["misfit"] and f["rho1"] > 0.9
    assert any("RMS" in r for r in f["reasons"]) and any("correlated" in r for r in f["reasons"])


def test_between_records_variance_by_hand() -> None:
    # θ = 1, 2, 3 with σ = 0.5: w = 4 each, θ̄ = 2, Q = 4·(1 + 0 + 1) = 8,
    # S1 = 12, S2 = 48: τ² = (8 − 2)/(12 − 4) = 0.75
    assert model_error.between_records_variance(
        [(1.0, 0.5), (2.0, 0.5), (3.0, 0.5)]
    ) == pytest.approx(0.75)
    # records agreeing within their σ: no extra variance
    assert model_error.between_records_variance([(1.0, 1.0), (1.1, 1.0)]) == 0.0
    assert model_error.between_records_variance([(1.0, 1.0)]) == 0.0


def test_current_noise_passed_on_by_the_simulation_is_no_misfit(tmp_path) -> None:
    """The simulated U_b is driven by the measured current: its sensor noise reaches the
    residual (R_0·σ_I ≈ σ_n on the test cell's records), so RMS ≈ √2·σ_n is still noise."""
    rng = np.random.default_rng(3)
    noise = 0.02 * rng.standard_normal(500)
    passed_on = 0.02 * rng.standard_normal(500)
    write_signals(tmp_path / "c.csv", noise - passed_on, noise)
    f = model_error.record_misfit(tmp_path / "c.csv", 0.1)
    assert f["residual_rms_V"] == pytest.approx(0.02 * math.sqrt(2), rel=0.1)
    assert f["input_noise_sigma_V"] == pytest.approx(0.02, rel=0.2)
    assert f["white_sigma_V"] == pytest.approx(0.02 * math.sqrt(2), rel=0.2)
    assert not f["misfit"], f


def test_the_new_laws_move_in_their_own_units_from_the_thesis_value() -> None:
    """w_E (B1′) and R_1f (B8′) are linear parameters in [0, 1] and [0, 50 mOhm]; R_1f starts
    at 0 Ohm, so its step is a milliohm (``space.UNITS``), not a fraction of its start."""
    w, floor = free_parameter("Battery.w_E", 1.0), free_parameter("Battery.R_1f", 0.0)
    assert (w.lower, w.upper, w.log, w.unit) == (0.0, 1.0, False, None)
    assert (floor.lower, floor.upper, floor.log, floor.unit) == (0.0, 0.05, False, 1e-3)


def test_a_k_starting_at_zero_moves_by_the_fits_difference_step() -> None:
    """(B12)'s A_k and (B12′)'s gamma_k start at 0 in the kinetic candidates: their scale is 1
    (``space.UNITS``), so the fits' forward difference FD_STEP in the scaled space moves them
    by FD_STEP itself.  Scaled by its start (1e-12 for 0) the step moved A_k by 1e-16 and no
    fit moved it."""
    base = physical_defaults()
    assert base["Battery"]["A_k"] == base["Battery"]["gamma_k"] == 0.0
    space = ParameterSpace.from_keys(["Battery.A_k", "Battery.gamma_k"], base)
    u = space.x0()
    assert space.unscale(u + FD_STEP) - space.unscale(u) == pytest.approx([FD_STEP, FD_STEP])
    lo, hi = space.bounds
    assert space.unscale(lo).tolist() == [-5.0, 0.0]
    assert space.unscale(hi).tolist() == [0.99, 4.0]


def test_the_candidates_are_compared_on_a_quarter_of_a_1_khz_records_samples() -> None:
    """1 in rate // 250 samples (1 kHz: 4, 500 Hz: 2); below 500 Hz all of them."""

    def inputs(*rates):
        return [SimpleNamespace(record=SimpleNamespace(sample_rate=r)) for r in rates]

    assert stage_inputs.screen_factor(inputs(1000.0, 999.9999)) == 4
    assert stage_inputs.screen_factor(inputs(1000.0, 500.0)) == 2
    assert stage_inputs.screen_factor(inputs(499.0)) == 1
    assert stage_inputs.screen_factor(inputs(250.0)) == 1
