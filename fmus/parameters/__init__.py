"""Parameter files: one JSON format everywhere in the package.

Format (MODEL.md §A)::

    {"_comment": "optional free text",
     "Battery": {"K_E": 0.0072, "R_00": 0.006},
     "Engine2": {"J": 5.1}}

Top-level keys are FMU names (``fmus.spec.SPECS``), inner keys are parameter names of that FMU,
values are numbers in the variable's SI unit (booleans for Boolean parameters).  Partial files
are allowed; unknown FMUs or names, non-parameters and out-of-range values are errors that name
the file, the FMU, the parameter and the value.

One more annotation, ``"_K_t_source"``: where the file's K_t table (``Battery.T_Kt_1..6``,
``K_t_1..6``, the cold-capacity law of MODEL.md (B2)/§1.5) comes from — a capacity test
(``crank estimate capacity``) or the defaults.  A diagnosis's forecast cools the battery by that
table and says which one it was (``kt_source``).

Two sets ship with the package: ``physical_defaults.json`` (complete; the start values of the
built FMUs) and ``thesis_preset.json`` (Tables 4.2/4.4 as printed, not physically
interpretable, see its ``_comment``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..spec import SPECS
from .files import read_json

HERE = Path(__file__).resolve().parent
PHYSICAL_DEFAULTS = HERE / "physical_defaults.json"
THESIS_PRESET = HERE / "thesis_preset.json"

ParameterSet = dict[str, dict[str, Any]]

MAX_PARAMETER_BYTES = 2**20
"""Largest parameter file read: a complete set of every FMU is about 3 KiB."""


KT_SOURCE = "_K_t_source"
"""Top-level key naming where a file's K_t table comes from (free text, module docstring)."""

ANNOTATIONS = ("_comment", KT_SOURCE)
"""Top-level keys that are text about the file, not FMU sections."""

KT_NAMES = tuple(f"T_Kt_{i}" for i in range(1, 7)) + tuple(f"K_t_{i}" for i in range(1, 7))
"""The Battery parameters of the K_t(T) table (MODEL.md §1.5: six breakpoints)."""

DEFAULT_KT_SOURCE = (
    "the defaults of MODEL.md §1.5 (ASSUMED typical relative capacities of a truck battery, "
    "not measured on this one)"
)
"""What a table equal to the physical defaults' is said to come from."""


class ParameterError(ValueError):
    """A parameter file or parameter value is not acceptable; the message says where and why."""


def validate(params: ParameterSet, source: str = "<parameters>") -> ParameterSet:
    """Check a nested {FMU: {name: value}} mapping against the FMU specs and return it.

    ``source`` names the origin (usually the file path) in every message.
    """
    if not isinstance(params, dict):
        raise ParameterError(f"{source}: top level must be a JSON object keyed by FMU name")
    out: ParameterSet = {}
    for fmu, values in params.items():
        if fmu in ANNOTATIONS:
            if not isinstance(values, str):
                raise ParameterError(f"{source}: {fmu} = {values!r} must be text")
            continue
        spec = SPECS.get(fmu)
        if spec is None:
            raise ParameterError(
                f"{source}: unknown FMU {fmu!r}; expected one of {', '.join(sorted(SPECS))}"
            )
        if not isinstance(values, dict):
            raise ParameterError(f"{source}: {fmu} must map parameter names to values")
        checked: dict[str, Any] = {}
        for name, value in values.items():
            var = spec.by_name.get(name)
            if var is None or var.kind != "parameter":
                known = ", ".join(v.name for v in spec.of_kind("parameter"))
                what = "is not a parameter" if var is not None else "is unknown"
                raise ParameterError(f"{source}: {fmu}.{name} {what}; parameters of {fmu}: {known}")
            if var.type == "Boolean":
                if not isinstance(value, bool):
                    raise ParameterError(f"{source}: {fmu}.{name} = {value!r} must be true/false")
            elif isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{source}: {fmu}.{name} = {value!r} is not a number")
            else:
                problem = var.check(float(value))
                if problem:
                    raise ParameterError(
                        f"{source}: {fmu}.{name} = {value!r} [{var.unit}] {problem} "
                        f"({var.description})"
                    )
            checked[name] = value
        out[fmu] = checked
    return out


def load(path: str | Path) -> ParameterSet:
    """Read and validate a parameter file; errors name the file."""
    path = Path(path)
    try:
        raw = read_json(path, "parameter file", MAX_PARAMETER_BYTES)
    except FileNotFoundError:
        raise ParameterError(f"{path}: parameter file not found") from None
    except json.JSONDecodeError as e:
        raise ParameterError(f"{path}: not valid JSON: {e}") from None
    except RecursionError:
        raise ParameterError(f"{path}: nested too deeply to be a parameter file") from None
    except UnicodeDecodeError as e:
        raise ParameterError(
            f"{path}: not UTF-8 text (byte {e.object[e.start]:#04x} at offset {e.start}); "
            "save the parameter file as UTF-8 JSON"
        ) from None
    if isinstance(raw, dict) and "stage" in raw and ("weighted" in raw or "final" in raw):
        raise ParameterError(
            f"{path}: is a stage's estimates.json, not a parameter file; give the "
            f"parameters.json beside it ({path.with_name('parameters.json')})"
        )
    return validate(raw, str(path))


def save(
    params: ParameterSet,
    path: str | Path,
    comment: str | None = None,
    kt_source: str | None = None,
) -> None:
    """Write a parameter set in the package format (validated first, so files stay loadable);
    ``kt_source``: where its K_t table comes from (``KT_SOURCE``)."""
    validate(params, str(path))
    doc: dict[str, Any] = {"_comment": comment} if comment else {}
    if kt_source:
        doc[KT_SOURCE] = kt_source
    doc.update(params)
    Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def stated_kt_source(path: str | Path) -> str | None:
    """The ``_K_t_source`` a parameter file states (None if it states none); the file is
    assumed loadable (``load`` first: its errors name the file)."""
    raw = read_json(Path(path), "parameter file", MAX_PARAMETER_BYTES)
    return raw.get(KT_SOURCE) if isinstance(raw, dict) else None


def kt_source(params: ParameterSet, stated: str | None, where: str) -> str:
    """Where the K_t table of ``params`` comes from: what its file states; else the defaults'
    if the table equals theirs (or ``params`` sets none of it); else ``where`` (the file),
    source not stated."""
    if stated:
        return stated
    battery = params.get("Battery", {})
    defaults = physical_defaults()["Battery"]
    if all(battery.get(k, defaults[k]) == defaults[k] for k in KT_NAMES):
        return DEFAULT_KT_SOURCE
    return f"{where} (which does not say where its K_t table comes from)"


_DEFAULTS_TEXT = PHYSICAL_DEFAULTS.read_text(encoding="utf-8")
"""Read at import: inside an FMU the extraction folder may be gone when a later instance starts."""


def physical_defaults() -> ParameterSet:
    """The complete physical default set (a fresh copy each call)."""
    return validate(json.loads(_DEFAULTS_TEXT), str(PHYSICAL_DEFAULTS))


def thesis_preset() -> ParameterSet:
    """Thesis Tables 4.2/4.4 as printed (partial; combine with ``merge``)."""
    return load(THESIS_PRESET)


def merge(base: ParameterSet, *overrides: ParameterSet) -> ParameterSet:
    """Later sets win, name by name; the inputs are not modified."""
    out = {fmu: dict(values) for fmu, values in base.items()}
    for override in overrides:
        for fmu, values in override.items():
            out.setdefault(fmu, {}).update(values)
    return out
