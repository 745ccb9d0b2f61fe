"""``documentation/index.html`` inside each FMU, generated from the spec and the physics.

An engineer who imports ``Engine2.fmu`` into another tool should find, inside the FMU, the
equations it implements (with thesis / MODEL.md numbers), every variable with unit, range and
description, the parameter sets it was built with, and the assumptions and errata.  All of it
is generated from the same sources the FMU runs, so it cannot drift.
"""

from __future__ import annotations

import html
import inspect
import json
from types import ModuleType

from ..parameters import physical_defaults, thesis_preset
from ..physics import battery, engine, geometry, starter
from ..spec import FmuSpec

PHYSICS: dict[str, tuple[ModuleType, ...]] = {
    "Battery": (battery,),
    "StarterMotor1": (starter,),
    "StarterMotor2": (starter,),
    "Engine1": (engine, geometry),
    "Engine2": (engine, geometry),
}

NOTES = """
<h2>Conventions, assumptions and errata</h2>
<ul>
<li>SI units inside (rad/s, K, A, V, N.m, A.s); rpm and degC only as display units.</li>
<li>I &ge; 0 is the discharge current (thesis eq. 3.3 has the opposite sign, erratum 5).</li>
<li>T_em on the connection is the torque delivered to the crankshaft (MODEL.md &sect;A).</li>
<li>&theta; = 0 is the gas-exchange TDC of cylinder 1; its firing TDC is at 2&pi; (erratum 11).</li>
<li>Eq. 3.16 misses d/dt; Table 4.4's L_em = 0 is singular, so L_em &gt; 0 (erratum 1).</li>
<li>Eqs. 3.20/3.44 print "I" for the inertia J (erratum 2).</li>
<li>Eq. 3.27/3.42: the reciprocating term is used with the corrected sign and denominator
(MODEL.md (E1)); parameter <code>thesis_literal</code> restores the printed form (erratum 4).</li>
<li>Eq. 3.1 uses the electrolyte temperature in K (erratum 6); eq. 3.8's log is ln (erratum 7).</li>
<li>The friction constants c_1, c_2, c_3 of Taraza et al. were not accessible; MODEL.md &sect;3.6
gives derived placeholders and a calibrated default set.</li>
<li>Friction is applied as T_f&middot;tanh(&omega;/&omega;_s) so standstill and rock-back are
well posed (MODEL.md &sect;3.6, not in the thesis).</li>
<li>States are integrated inside doStep with an embedded Dormand-Prince 5(4) method
(tolerance <code>rtol</code>, substep bound <code>h_max</code>); inputs are held over the step.</li>
<li>On Linux a bad parameter, an empty battery or a diverging state gives fmi2Error with a log
message (through the status shim in <code>binaries/linux64</code>); on Windows the plain
pythonfmu DLL gives fmi2Discard from doStep instead.</li>
<li>The thesis preset reproduces Tables 4.2/4.4 as printed; it is <b>not</b> physically
interpretable (MODEL.md &sect;1.6, &sect;2.4, &sect;6).</li>
</ul>
"""


def _variables_table(spec: FmuSpec, defaults: dict) -> str:
    rows = []
    for v in spec.variables:
        variability = "tunable" if v.tunable else ("fixed" if v.kind == "parameter" else "")
        default = defaults.get(v.name, "")
        rows.append(
            "<tr>"
            + "".join(
                f"<td>{html.escape(str(x))}</td>"
                for x in (
                    v.name,
                    v.kind,
                    variability,
                    v.unit,
                    "" if v.lo is None else f"{'>' if v.lo_open else '>='} {v.lo:g}",
                    "" if v.hi is None else f"<= {v.hi:g}",
                    default,
                    ", ".join(v.depends_on),
                    v.description,
                )
            )
            + "</tr>"
        )
    head = "".join(
        f"<th>{h}</th>"
        for h in (
            "name",
            "causality",
            "variability",
            "unit",
            "min",
            "max",
            "default",
            "feedthrough from",
            "description",
        )
    )
    return (
        f"<table border='1' cellspacing='0' cellpadding='3'><tr>{head}</tr>{''.join(rows)}</table>"
    )


def _physics_source(modules: tuple[ModuleType, ...]) -> str:
    parts = []
    for module in modules:
        parts.append(f"<h3>{html.escape(module.__name__.split('.')[-1])}.py</h3>")
        parts.append(f"<pre>{html.escape(inspect.getsource(module))}</pre>")
    return "".join(parts)


def render(spec: FmuSpec) -> str:
    """The complete HTML page for one FMU."""
    defaults = physical_defaults()[spec.name]
    preset = thesis_preset().get(spec.name, {})
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{spec.name}</title></head><body>
<h1>{spec.name}</h1>
<p>{html.escape(spec.description)}</p>
<p>From Andersson, <i>Modelling of Cranking Behaviour in Heavy Duty Truck Engines</i>
(Link&ouml;ping 2014) and the project's equation-level specification MODEL.md.</p>
<h2>Variables</h2>
{_variables_table(spec, defaults)}
<h2>Parameter sets</h2>
<p>The FMU carries the <b>physical defaults</b> as start values. Thesis preset for this FMU
(set these values to reproduce Tables 4.2/4.4 as printed):</p>
<pre>{html.escape(json.dumps(preset, indent=2))}</pre>
{NOTES}
<h2>Equations (the code this FMU runs, with equation numbers in the docstrings)</h2>
{_physics_source(PHYSICS[spec.name])}
</body></html>
"""
