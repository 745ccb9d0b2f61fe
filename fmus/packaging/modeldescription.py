"""Complete pythonfmu's modelDescription.xml from the variable tables of ``fmus.spec``.

pythonfmu 0.7.0 writes no units, min/max, ``dependencies`` or ``InitialUnknowns``
(FMI-NOTES.md), so ``fmpy validate`` rejects its FMUs and an importer cannot see the
algebraic loop of Model 2.  This module adds, per FMI 2.0:

* ``<UnitDefinitions>`` with SI base-unit exponents and display units (degC, rpm, deg);
* ``unit``, ``min``, ``max`` (and ``displayUnit``) on every variable that has them;
* ``start`` of every Real parameter written with ``repr`` (pythonfmu's ``%.16g`` is not
  round-trip safe: 13.166666666666666 became 13.16666666666667);
* ``<Outputs>`` with the true direct-feedthrough ``dependencies`` (MODEL.md §A);
* ``<InitialUnknowns>``: every output, depending on its feedthrough inputs and the parameters.

pythonfmu3 (FMI 3.0) leaves out the same, and the same is added to its XML in FMI 3.0's form:
typed elements (``Float64``, ``Int32``, ``Boolean``) instead of ``ScalarVariable``, and
``<Output>``/``<InitialUnknown>`` elements whose dependencies are value references, not
indices.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from xml.dom import minidom

from ..parameters import physical_defaults
from ..physics.units import RPM_PER_RAD_S, T_ZERO_CELSIUS
from ..spec import FmuSpec

# name: (base-unit exponents, factor to SI base units or None).  N.m/Pa0.5 has non-integer
# exponents, which FMI 2.0 cannot express: it is declared without a BaseUnit.
UNITS: dict[str, dict[str, float]] = {
    "1": {},
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1},
    "A": {"A": 1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
    "H": {"kg": 1, "m": 2, "s": -2, "A": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "rpm": {"rad": 1, "s": -1, "factor": 1.0 / RPM_PER_RAD_S},
    "K": {"K": 1},
    "s": {"s": 1},
    "s/rad": {"s": 1, "rad": -1},
    "A.s": {"A": 1, "s": 1},
    "kg": {"kg": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "Pa": {"kg": 1, "m": -1, "s": -2},
    "Pa.s": {"kg": 1, "m": -1, "s": -1},
    "m": {"m": 1},
    "m2": {"m": 2},
    "m3": {"m": 3},
    "J/K": {"kg": 1, "m": 2, "s": -2, "K": -1},
    "K/W": {"kg": -1, "m": -2, "s": 3, "K": 1},
    "V/K": {"kg": 1, "m": 2, "s": -3, "A": -1, "K": -1},
    "N.m/Pa0.5": {},
}
DISPLAY_UNITS: dict[str, tuple[str, float, float]] = {
    "K": ("degC", 1.0, -T_ZERO_CELSIUS),
    "rad/s": ("rpm", RPM_PER_RAD_S, 0.0),
    "rad": ("deg", 180.0 / math.pi, 0.0),
}
_BASE_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


def _fmt(x: float) -> str:
    return repr(float(x))


def _unit_definitions(units: set[str]) -> ET.Element:
    node = ET.Element("UnitDefinitions")
    for name in sorted(units):
        unit = ET.SubElement(node, "Unit", {"name": name})
        exps = UNITS[name]
        base = {k: str(int(exps[k])) for k in _BASE_ORDER if exps.get(k)}
        if "factor" in exps:
            base["factor"] = _fmt(exps["factor"])
        if base:
            ET.SubElement(unit, "BaseUnit", base)
        if name in DISPLAY_UNITS:
            disp, factor, offset = DISPLAY_UNITS[name]
            attrs = {"name": disp, "factor": _fmt(factor)}
            if offset:
                attrs["offset"] = _fmt(offset)
            ET.SubElement(unit, "DisplayUnit", attrs)
    return node


def complete(xml_text: bytes, spec: FmuSpec, fmi: int = 2) -> bytes:
    """Return the completed modelDescription.xml for ``spec`` (input: pythonfmu's XML, or
    pythonfmu3's with `fmi` 3)."""
    root = ET.fromstring(xml_text)
    variables = root.find("ModelVariables")
    if variables is None:
        raise ValueError(f"{spec.name}: modelDescription.xml has no ModelVariables")
    index: dict[str, int] = {}
    used_units: set[str] = set()
    defaults = physical_defaults()[spec.name]
    # FMI 2.0: ScalarVariable elements with the type inside, referred to by position (from 1);
    # FMI 3.0: the typed elements themselves, referred to by value reference.
    elements = variables.findall("ScalarVariable") if fmi == 2 else list(variables)
    for i, sv in enumerate(elements, start=1):
        name = sv.get("name", "")
        if fmi == 3 and sv.get("causality") == "independent":
            sv.set("unit", "s")  # the time (``fmus.slaves.fmi3``), not a variable of the table
            used_units.add("s")
            continue
        var = spec.by_name.get(name)
        if var is None:
            raise ValueError(f"{spec.name}: variable {name!r} is not in fmus.spec")
        index[name] = i if fmi == 2 else int(sv.get("valueReference", ""))
        typed = sv[0] if fmi == 2 else sv
        if var.type == "Real":
            if var.kind == "parameter":
                typed.set("start", _fmt(defaults[var.name]))
            typed.set("unit", var.unit)
            used_units.add(var.unit)
            if var.unit in DISPLAY_UNITS:
                typed.set("displayUnit", DISPLAY_UNITS[var.unit][0])
        if var.type != "Boolean":
            if var.lo is not None:
                typed.set("min", _fmt(var.lo) if var.type == "Real" else str(int(var.lo)))
            if var.hi is not None:
                typed.set("max", _fmt(var.hi) if var.type == "Real" else str(int(var.hi)))
    if set(index) != set(spec.by_name):
        missing = sorted(set(spec.by_name) - set(index))
        raise ValueError(f"{spec.name}: variables missing from the FMU: {missing}")

    # UnitDefinitions go right after CoSimulation (schema order).
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    cosim = root.find("CoSimulation")
    position = list(root).index(cosim) + 1 if cosim is not None else 0
    root.insert(position, _unit_definitions(used_units))

    structure = root.find("ModelStructure")
    if structure is not None:
        root.remove(structure)
    structure = ET.SubElement(root, "ModelStructure")
    parameters = sorted(index[v.name] for v in spec.of_kind("parameter"))
    outputs = [
        (index[v.name], sorted(index[n] for n in v.depends_on)) for v in spec.of_kind("output")
    ]
    if fmi == 2:
        output_list = ET.SubElement(structure, "Outputs")
        initial_list = ET.SubElement(structure, "InitialUnknowns")
        for i, deps in outputs:
            ET.SubElement(output_list, "Unknown", _unknown("index", i, deps))
        for i, deps in outputs:
            ET.SubElement(initial_list, "Unknown", _unknown("index", i, sorted(deps + parameters)))
    else:
        for i, deps in outputs:
            ET.SubElement(structure, "Output", _unknown("valueReference", i, deps))
        for i, deps in outputs:
            unknown = _unknown("valueReference", i, sorted(deps + parameters))
            ET.SubElement(structure, "InitialUnknown", unknown)
    pretty = minidom.parseString(ET.tostring(root, encoding="unicode"))
    text = "\n".join(line for line in pretty.toprettyxml(indent="  ").splitlines() if line.strip())
    return (
        (text + "\n")
        .encode("utf-8")
        .replace(b'<?xml version="1.0" ?>', b'<?xml version="1.0" encoding="UTF-8"?>', 1)
    )


def _unknown(key: str, index: int, deps: list[int]) -> dict[str, str]:
    return {
        key: str(index),
        "dependencies": " ".join(map(str, deps)),
        "dependenciesKind": " ".join("dependent" for _ in deps),
    }
