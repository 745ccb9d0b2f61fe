"""What a diagnosis holds fixed: the calibrated engine and starter, and the new battery.

The calibration is the ``parameters.json`` of ``crank estimate cranking`` (``Engine<N>`` and
``StarterMotor<N>`` sections); the "new battery" reference is the battery stage's result
(``crank estimate battery``), either in the same file's ``Battery`` section or in a separate
``--battery`` file.  The ``estimates.json`` beside the calibration's parameters.json gives the
calibrated values' standard deviations (``diagnosis.uncertainty``).  Missing values fall back
to the physical defaults (MODEL.md §1.5, §2.3, §3.6), and the report says which reference was
used, because the ratios R_00/R_00,new and C_0/C_0,new mean only as much as that reference.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cranking.systems import full_parameters, system
from fmus.parameters import (
    KT_NAMES,
    ParameterError,
    ParameterSet,
    kt_source,
    load,
    stated_kt_source,
)

from .uncertainty import (
    CalibrationRange,
    CalibrationUncertainty,
    ModelError,
    calibration_range_of,
    calibration_uncertainty,
    model_error_of,
)

CONDITION_PARAMETERS = ("SOC_0", "T_amb")
"""Battery values a diagnosis sets itself (the record's operating point and the fit)."""


@dataclass(frozen=True)
class Calibration:
    """The fixed part of a diagnosis."""

    model: int
    parameters: ParameterSet
    """Complete parameters of the model's three FMUs (defaults < calibration < battery file)."""
    sources: dict[str, str]
    """Where the engine, starter and new-battery values came from (file names or "defaults"),
    and ``K_t_table``: where the battery's cold-capacity law comes from, on which the
    forecast's cooling rests (``fmus.parameters.kt_source``)."""
    uncertainty: CalibrationUncertainty = field(default_factory=CalibrationUncertainty)
    """σ (and correlation) of the calibrated engine/starter values (empty: taken as exact);
    they enter the diagnosis's uncertainty budget."""
    model_error: ModelError | None = None
    """The model error the new battery's calibration declared (its estimates.json's
    ``model_error.diagnosis``), or None: a budget term of its own (``diagnosis.uncertainty``)."""
    soc_range: CalibrationRange | None = None
    """The SOC range of the records that model error was judged on and the error's trend
    toward its edges: an estimate outside extrapolates the model (``diagnosis.uncertainty``,
    ``extrapolation``); None for a battery file without that stage entry."""

    @property
    def new_battery(self) -> dict[str, Any]:
        return self.parameters[system(self.model).battery]


def load_calibration(
    path: Path, battery_path: Path | None = None, model: int | None = None
) -> Calibration:
    """Read and check the calibration; ParameterError (one line: file, field, value) if unusable.

    The model follows from the engine section in the file; ``model`` must agree with it.
    """
    cal = load(path)
    engines = [n for n in (1, 2) if cal.get(f"Engine{n}")]
    if model is None:
        if not engines:
            raise ParameterError(
                f"{path}: no engine parameters (Engine1 or Engine2 section); "
                f"sections found: {', '.join(sorted(cal)) or 'none'}"
            )
        if len(engines) > 1:
            raise ParameterError(f"{path}: holds Engine1 and Engine2; say which with --model")
        model = engines[0]
    elif model not in engines:
        other = [f"Engine{n}" for n in engines]
        found = f"it is for Model {engines[0]} ({other[0]})" if other else "no Engine section"
        raise ParameterError(
            f"{path}: Engine{model}: calibration for Model {model} expected, {found}"
        )
    s = system(model)
    for name in cal:
        if name.startswith(("Engine", "StarterMotor")) and name not in s.components:
            raise ParameterError(
                f"{path}: {name}: section of the other model in a Model {model} calibration"
            )
    sources = {"engine": str(path), "starter": str(path) if cal.get(s.starter) else "defaults"}
    battery = dict(cal.get(s.battery, {}))
    sources["new_battery"] = str(path) if battery else "defaults"
    bat: ParameterSet = {}
    if battery_path is not None:
        bat = load(battery_path)
        if not bat.get(s.battery):
            raise ParameterError(
                f"{battery_path}: Battery: no battery parameters (the battery stage's "
                f"parameters.json has a Battery section); sections found: "
                f"{', '.join(sorted(bat)) or 'none'}"
            )
        battery.update(bat[s.battery])
        sources["new_battery"] = str(battery_path)
    for name in CONDITION_PARAMETERS:
        battery.pop(name, None)
    sources["K_t_table"] = _kt_source(((path, cal), (battery_path, bat)), s.battery)
    overrides = {k: v for k, v in cal.items() if k in s.components and k != s.battery}
    parameters = full_parameters(model, overrides, {s.battery: battery})
    uncertainty = calibration_uncertainty(path, s.components)
    stage_file = battery_path if battery_path is not None else path
    model_error = model_error_of(stage_file)
    soc_range = calibration_range_of(stage_file)
    return Calibration(model, parameters, sources, uncertainty, model_error, soc_range)


def _kt_source(files: tuple[tuple[Path | None, ParameterSet], ...], section: str) -> str:
    """Where the K_t table comes from: the last of ``files`` that sets any of it (the battery
    file overrides the calibration's), else the defaults."""
    where, params = None, {}
    for f, p in files:
        if f is not None and any(k in p.get(section, {}) for k in KT_NAMES):
            where, params = f, p
    stated = stated_kt_source(where) if where is not None else None
    return kt_source({"Battery": params.get(section, {})}, stated, str(where))
