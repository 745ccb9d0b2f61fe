"""The two coupled cranking systems of the thesis (Figure 3.1, MODEL.md §A).

Model N = Battery + StarterMotorN + EngineN, wired as::

    Battery.U_b ──► StarterMotorN.U_b        StarterMotorN.I ──► Battery.I
    StarterMotorN.T_em ──► EngineN.T_em      EngineN.omega ──► StarterMotorN.omega

This module only says *which* FMUs and connections; the SSP files written by
``build_fmus.py`` carry the same description for other tools and for the master.
"""

from __future__ import annotations

from dataclasses import dataclass

from fmus.parameters import ParameterSet, merge, physical_defaults
from fmus.physics.units import T_ZERO_CELSIUS


@dataclass(frozen=True)
class CrankSystem:
    """Component names and connections (src, src_var, dst, dst_var) of one model."""

    model: int
    battery: str
    starter: str
    engine: str

    @property
    def components(self) -> tuple[str, str, str]:
        return (self.battery, self.starter, self.engine)

    @property
    def connections(self) -> tuple[tuple[str, str, str, str], ...]:
        b, s, e = self.components
        return (
            (b, "U_b", s, "U_b"),
            (s, "I", b, "I"),
            (s, "T_em", e, "T_em"),
            (e, "omega", s, "omega"),
        )


SYSTEMS: dict[int, CrankSystem] = {
    n: CrankSystem(n, "Battery", f"StarterMotor{n}", f"Engine{n}") for n in (1, 2)
}


def system(model: int) -> CrankSystem:
    """The system of Model 1 or Model 2 (ValueError otherwise)."""
    try:
        return SYSTEMS[model]
    except KeyError:
        raise ValueError(f"model must be 1 or 2, got {model!r}") from None


def operating_point(
    model: int,
    temperature_C: float,
    SOC_0: float,
    oil_C: float | None = None,
    battery_C: float | None = None,
) -> ParameterSet:
    """Parameters fixing the temperatures of the temperature-dependent FMUs and start SOC.

    One temperature for all by default (the thesis's test cell: T_oil = T_amb, MODEL.md §3.7).
    Apart where they are known (an on-board warm restart: oil at 60 °C, air at −10 °C): the
    engine's ``T_amb`` enters only the oil viscosity μ(T_oil) of its friction (eq. 3.39), so
    it gets ``oil_C``; the battery's ``T_amb`` is its surroundings and the electrolyte's start
    temperature (K_t, E_m, B11 of MODEL.md §1), so it gets ``battery_C``.  °C is accepted here
    because this is the user edge; inside, temperatures are in kelvin.
    """
    s = system(model)
    T_bat = (temperature_C if battery_C is None else battery_C) + T_ZERO_CELSIUS
    T_oil = (temperature_C if oil_C is None else oil_C) + T_ZERO_CELSIUS
    return {s.battery: {"T_amb": T_bat, "SOC_0": SOC_0}, s.engine: {"T_amb": T_oil}}


def model_sections(
    model: int, sections: ParameterSet | None, source: str
) -> tuple[ParameterSet, list[str]]:
    """The sections of a parameter file (``source``: its name, for the message) that are FMUs
    of Model ``model``, and the names of the others, ignored: one file may cover both models
    (the thesis preset does).  A file none of whose FMUs is in the model is refused: it would
    change nothing and the run would use the defaults while the user believes it used the
    file (a Model 1 file given to Model 2)."""
    s = system(model)
    given = dict(sections or {})
    ignored = sorted(name for name in given if name not in s.components)
    if given and len(ignored) == len(given):
        other = 2 if model == 1 else 1
        hint = (
            f"is it a Model {other} file (--model {other})?"
            if set(ignored) <= set(system(other).components)
            else "nothing of it would be used"
        )
        raise ValueError(
            f"{source}: none of its FMUs ({', '.join(ignored)}) is in Model {model} "
            f"({', '.join(s.components)}); {hint}"
        )
    return {name: v for name, v in given.items() if name not in ignored}, ignored


def full_parameters(model: int, *overrides: ParameterSet) -> ParameterSet:
    """Physical defaults of the model's three FMUs with ``overrides`` applied in order."""
    s = system(model)
    defaults = physical_defaults()
    base = {name: defaults[name] for name in s.components}
    merged = merge(base, *overrides)
    extra = sorted(set(merged) - set(s.components))
    if extra:
        raise ValueError(f"parameters for FMUs not in Model {model}: {', '.join(extra)}")
    return merged
