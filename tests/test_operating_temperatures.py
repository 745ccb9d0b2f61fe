"""Oil, battery and ambient temperatures apart in a diagnosis's operating point (issue #19).

The engine's ``T_amb`` enters only the oil viscosity of its friction (eq. 3.39), the battery's
its own thermal state (B11, K_t): a warm restart (oil 60 °C, air −10 °C) must not be diagnosed
as a cold engine.  No simulation: the record's channels → the fit's base parameters.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cranking.systems import full_parameters, operating_point
from diagnosis.calibration import Calibration
from diagnosis.condition import condition_space, prepare_record
from estimation.record import CrankingRecord
from fmus.physics.engine import oil_viscosity
from fmus.physics.units import T_ZERO_CELSIUS
from testcell.cell import CellSettings, make_cranking


@pytest.fixture(scope="module")
def made():
    return make_cranking(
        CellSettings(sample_rate=1000.0), {}, -10.0, 0.7, np.random.default_rng(2)
    ).record


def _with(record: CrankingRecord, **channels_C: float) -> CrankingRecord:
    n = len(record)
    channels = {k: np.full(n, v + T_ZERO_CELSIUS) for k, v in channels_C.items()}
    return CrankingRecord(record.t, record.I, record.U_b, record.omega, channels, record.meta)


def test_operating_point_puts_oil_on_the_engine_and_the_battery_its_own():
    op = operating_point(2, -10.0, 0.7, oil_C=60.0, battery_C=-2.0)
    assert op["Engine2"]["T_amb"] == pytest.approx(333.15)
    assert op["Battery"]["T_amb"] == pytest.approx(271.15) and op["Battery"]["SOC_0"] == 0.7
    same = operating_point(2, -10.0, 0.7)
    assert same["Engine2"]["T_amb"] == same["Battery"]["T_amb"] == pytest.approx(263.15)
    # what it changes: the friction's oil viscosity at 60 °C is 1/300 of that at −10 °C
    assert oil_viscosity(333.15) < oil_viscosity(263.15) / 100


@pytest.mark.parametrize(
    ("channels", "oil", "battery", "oil_from"),
    [
        ({}, -10.0, -10.0, "ambient"),
        ({"T_oil": 60.0, "T_bat": -2.0, "T_cool": 70.0}, 60.0, -2.0, "channel T_oil"),
        ({"T_cool": 70.0}, 70.0, -10.0, "channel T_cool"),
    ],
)
def test_record_channels_set_the_fit_temperatures(made, channels, oil, battery, oil_from):
    prep = prepare_record(_with(made, **channels), Path("warm.csv"))
    assert prep.temperatures["ambient_C"] == pytest.approx(-10.0)
    assert prep.oil_C == pytest.approx(oil) and prep.battery_C == pytest.approx(battery)
    assert prep.temperatures["oil_from"] == oil_from
    cal = Calibration(2, full_parameters(2), {})
    space = condition_space(
        cal, prep.temperature_C, ("Battery.SOC_0",), None, prep.oil_C, prep.battery_C
    )
    assert space.base["Engine2"]["T_amb"] == pytest.approx(oil + T_ZERO_CELSIUS)
    assert space.base["Battery"]["T_amb"] == pytest.approx(battery + T_ZERO_CELSIUS)


def test_summary_names_only_the_temperatures_that_differ():
    """A warm restart's summary says the oil was warm; a cold soak's names no second one."""
    from diagnosis.report import summary_text

    est = {"value": 0.7, "std": 0.01, "identifiable": True}
    d = {
        "temperature_C": -10.0,
        "sensors_words": "engine speed only",
        "estimates": {"SOC_0": est, "R_00_ratio": est, "C_0_ratio": {"identifiable": False}},
        "forecast": [],
        "temperatures": {"ambient_C": -10.0, "oil_C": -10.0, "battery_C": -10.2},
    }
    assert summary_text(d).startswith("From this cranking at -10 °C (engine speed only)")
    d["temperatures"] |= {"oil_C": 60.0, "battery_C": 5.0}
    assert summary_text(d).startswith(
        "From this cranking at -10 °C (oil +60 °C, battery +5 °C) (engine speed only)"
    )
