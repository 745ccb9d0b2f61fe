"""Small synthetic cranking records with known truth for the estimation tests.

The virtual test cell (``testcell.cell.make_cranking``) gives the noise-free signals of a
cold start (``Cranking.truth``); white sensor noise of the cell's size (current 3 A, voltage
20 mV, speed 1 rpm) is added here with its own generator, without the cell's per-record
offsets, so that the noise is what the estimator's uncertainty model assumes.  Short cranks at
a low sample rate keep every fit cheap.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from estimation import save_record
from fmus.parameters import ParameterSet
from fmus.physics.units import RPM_PER_RAD_S
from testcell.cell import SENSORS, CellSettings, make_cranking


def make_records(
    folder: Path,
    points: list[tuple[float, float]],
    *,
    truth: ParameterSet | None = None,
    model: int = 2,
    sample_rate: float = 400.0,
    dwell: float = 1.2,
    seed: int = 7,
) -> list[Path]:
    """One record per (temperature °C, SOC_0) in ``folder``; returns the files."""
    folder.mkdir(parents=True, exist_ok=True)
    cell = CellSettings(
        model=model,
        sample_rate=sample_rate,
        dwell=dwell,
        max_crank=dwell + 0.6,
        noise=0.0,
        adc_bits=0,
    )
    from cranking.systems import full_parameters

    params = full_parameters(model, truth or {})
    rng = np.random.default_rng(seed)
    files = []
    for k, (T, soc) in enumerate(points):
        c = make_cranking(cell, params, T, soc, np.random.default_rng(seed + k))
        r = c.record
        noisy = dataclasses.replace(
            r,
            I=c.truth["I"] + SENSORS["I"].noise * rng.standard_normal(len(r)),
            U_b=c.truth["U_b"] + SENSORS["U_b"].noise * rng.standard_normal(len(r)),
            omega=c.truth["omega"]
            + SENSORS["omega"].noise / RPM_PER_RAD_S * rng.standard_normal(len(r)),
        )
        path = folder / f"crank_{T:+.0f}C_{k + 1:02d}.csv"
        save_record(noisy, path)
        files.append(path)
    return files


def make_cell_records(
    folder: Path,
    points: list[tuple[float, float]],
    *,
    sample_rate: float = 400.0,
    dwell: float = 1.2,
    seed: int = 11,
) -> list[Path]:
    """Records as the test cell measures them: per-record sensor offsets, white noise and
    12-bit quantisation, the sensors' offset 1σ declared in the metadata (``sensor_accuracy``).
    The truth is the physical defaults (Model 2)."""
    from cranking.systems import full_parameters

    folder.mkdir(parents=True, exist_ok=True)
    cell = CellSettings(model=2, sample_rate=sample_rate, dwell=dwell, max_crank=dwell + 0.6)
    params = full_parameters(2, {})
    files = []
    for k, (T, soc) in enumerate(points):
        c = make_cranking(cell, params, T, soc, np.random.default_rng(seed + k))
        path = folder / f"crank_{T:+.0f}C_{k + 1:02d}.csv"
        save_record(c.record, path)
        files.append(path)
    return files
