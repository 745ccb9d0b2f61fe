"""The foreign battery's capacity test: what a data sheet's capacity-vs-temperature table is.

``crank estimate capacity`` turns the charge a battery delivers at several temperatures into
the package's K_t table (``estimation.capacity_test``).  For PyBaMM's string
(:mod:`testcell.pybamm_battery`: Sulzer2019, 12 cells, 225 A·h, isothermal) this runs that test
as a bench would: from full, a constant discharge at I_20 = C_20/20 = 11.25 A (the EN 50342-1
20-hour rate) to 1.75 V per cell (10.5 V per 12 V battery, the same standard's end voltage),
at each temperature in a fresh cell held at it; the delivered charge is PyBaMM's "Discharge
capacity [A.h]" when the cut-off is reached.

Measured (PyBaMM 26.12.1): 288 A·h at +25 °C and 290 A·h at −30 °C — PyBaMM's capacity does
not fall in the cold, since temperature enters its lead-acid set only through RT/F (module
text of :mod:`testcell.pybamm_battery`); a real battery's does (MODEL.md §1.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from estimation.capacity_test import COLUMNS
from fmus.physics.units import T_ZERO_CELSIUS

from . import pybamm_battery as pb

TEMPERATURES_C = (-30.0, -20.0, -10.0, 0.0, 25.0, 40.0)
"""Test temperatures [°C]: six, the K_t table's breakpoints, from the fleet's coldest forecast
(−30 °C) to a warm day."""

RATE_HOURS = 20.0
"""The discharge lasts nominally this long: I = C_20 / 20 h (EN 50342-1)."""

END_VOLTAGE_PER_CELL = 1.75
"""[V] End of discharge per cell (EN 50342-1: 10.5 V per 12 V battery)."""

RTOL, ATOL = 1e-6, 1e-8
"""IDAKLU's tolerances for the 20 h discharge (the delivered charge to 4 digits)."""


def delivered_charge(T_C: float) -> tuple[float, str]:
    """Charge [A·s] PyBaMM's full string delivers at I_20 to the end voltage at ``T_C`` [°C],
    and PyBaMM's reason for stopping (the end-voltage event, if the test ran as meant)."""
    pybamm = pb.require()
    T = T_C + T_ZERO_CELSIUS
    values = pybamm.ParameterValues(pb.PARAMETER_SET)
    values.update(
        {
            "Number of cells connected in series to make a battery": pb.CELLS,
            "Number of electrodes connected in parallel to make a cell": pb.SULZER_ELECTRODES
            * pb.STRING_CAPACITY_AH
            / pb.SULZER_CAPACITY_AH,
            "Nominal cell capacity [A.h]": pb.STRING_CAPACITY_AH,
            "Lower voltage cut-off [V]": END_VOLTAGE_PER_CELL,
            "Ambient temperature [K]": T,
            "Initial temperature [K]": T,
            "Current function [A]": pb.STRING_CAPACITY_AH / RATE_HOURS,
        }
    )
    solver = pybamm.IDAKLUSolver(rtol=RTOL, atol=ATOL)
    sim = pybamm.Simulation(pybamm.lead_acid.Full(), parameter_values=values, solver=solver)
    sol = sim.solve([0.0, 1.5 * RATE_HOURS * 3600.0])
    return float(sol["Discharge capacity [A.h]"].entries[-1]) * 3600.0, str(sol.termination)


def capacity_test(temperatures_C: Sequence[float] = TEMPERATURES_C) -> list[dict]:
    """One row per temperature: °C, A·s, PyBaMM's termination; raises PybammError where the
    discharge did not end at the end voltage (then it measured no capacity)."""
    rows = []
    for T_C in temperatures_C:
        q, why = delivered_charge(T_C)
        if "voltage" not in why.lower():
            raise pb.PybammError(
                f"capacity test at {T_C:+g} °C ended by {why}, not the end voltage"
            )
        rows.append({"temperature_C": T_C, "charge_As": q, "termination": why})
    return rows


def write_csv(rows: Sequence[dict], path: Path) -> Path:
    """The rows as the capacity-test CSV ``crank estimate capacity`` reads (°C, A·h)."""
    lines = [
        f"# PyBaMM {pb.MODEL} ({pb.PARAMETER_SET}), {pb.CELLS} cells, "
        f"{pb.STRING_CAPACITY_AH:g} A·h: discharge at C_20/{RATE_HOURS:g} h to "
        f"{END_VOLTAGE_PER_CELL:g} V per cell from full (testcell/pybamm_capacity.py)",
        ",".join(COLUMNS),
        *(f"{r['temperature_C']:g},{r['charge_As'] / 3600.0:.6f}" for r in rows),
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
