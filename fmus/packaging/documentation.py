"""``documentation/index.html`` inside each FMU, generated from the spec and the physics.

An engineer who imports ``Engine2.fmu`` into another tool should find, inside the FMU:

* how to use it: what the importing machine needs, which inputs to connect to which outputs
  of the other FMUs of Model 1 / Model 2, what the outputs are and which of them feed through
  (the algebraic loop of Model 2), which parameter set the start values are and how to apply
  the thesis preset, how the states start, how to step it and what its errors look like;
* the equations it implements, in readable form with thesis / MODEL.md numbers (the
  docstrings of the physics functions the FMU runs, and the friction sums of the engine as a
  readable transcription of the code);
* every variable with unit, range, default and description, the conventions and errata, and
  the complete physics source as an appendix.

All of it is generated from the sources the FMU runs (``fmus.spec``, ``fmus.parameters``,
``fmus.physics``), so it cannot drift.
"""

from __future__ import annotations

import html
import inspect
import json
import re
import sys
from collections.abc import Callable
from types import ModuleType, SimpleNamespace
from typing import Any

from .. import native
from ..parameters import physical_defaults, thesis_preset
from ..physics import battery, engine, geometry, starter
from ..spec import SPECS, FmuSpec

PHYSICS: dict[str, tuple[ModuleType, ...]] = {
    "Battery": (battery,),
    "StarterMotor1": (starter,),
    "StarterMotor2": (starter,),
    "Engine1": (engine, geometry),
    "Engine2": (engine, geometry),
}
"""Physics modules each FMU runs (the source appendix)."""

EQUATIONS: dict[str, tuple[tuple[ModuleType, tuple[str, ...]], ...]] = {
    "Battery": (
        (
            battery,
            (
                "emf",
                "capacity",
                "K_t",
                "state_of_charge",
                "depth_of_charge",
                "R_0",
                "R_1",
                "derivatives",
                "initial_charge",
            ),
        ),
    ),
    "StarterMotor1": ((starter, ("current_derivative_model1", "torque_model1")),),
    "StarterMotor2": ((starter, ("current_model2", "circuit_resistance_model2", "torque_model2")),),
    "Engine1": (
        (engine, ("acceleration", "cylinder_pressure", "oil_viscosity", "EngineTerms")),
        (geometry, ("CrankGeometry", "kinematics", "G3_abs", "phi_dot", "G4", "G5")),
    ),
}
EQUATIONS["Engine2"] = EQUATIONS["Engine1"]
"""Functions and classes whose docstrings state each FMU's equations, in reading order."""

SYSTEMS: dict[int, tuple[str, str, str]] = {
    n: ("Battery", f"StarterMotor{n}", f"Engine{n}") for n in (1, 2)
}
"""Members of Model 1 and Model 2 (MODEL.md §A, thesis Fig. 3.1; ``cranking.systems``).  The
connections follow from the names: every input is fed by the equally named output of another
member of the same model."""

REQUIREMENTS = """
<h3>What the importing machine needs</h3>
<ul>
<li>A CPython 3 interpreter, version &ge; 3.10, 64-bit. <b>No third-party packages</b>: the
physics is pure Python with the standard library's <code>math</code>; the FMU's own code and
pythonfmu's runtime <code>.py</code> files are in <code>resources/</code> and are put on
<code>sys.path</code> by the FMU itself. Unless it was built with <code>--pure</code>, the FMU
also carries compiled twins of its physics (<code>resources/*/_compiled/twins.abi3.so</code>,
CPython's stable ABI: every CPython &ge; 3.10 loads it); under any other Python it runs the
<code>.py</code> modules (same results, slower) and says so once in its log.</li>
<li><b>Python hosts</b> (fmpy, ecospy, libcosimpy, ...): nothing else; the FMU runs in the
host's interpreter and shares its GIL (use processes, not threads, for parallel runs).</li>
<li><b>Non-Python hosts on Linux</b> (C/C++ simulators): the wrapper in
<code>binaries/linux64</code> does not link libpython and starts an embedded interpreter.
Start the host with
<pre># from the Python installation the FMU should run on:
#   python3 -c "import sysconfig as s; print(s.get_config_var('LIBDIR'))"      -&gt; LIBDIR
#   python3 -c "import sysconfig as s; print(s.get_config_var('INSTSONAME'))"  -&gt; SONAME
#   python3 -c "import sys; print(sys.base_prefix)"                            -&gt; PREFIX
LD_PRELOAD=LIBDIR/SONAME PYTHONHOME=PREFIX your-simulator ...</pre>
Without LD_PRELOAD, <code>fmi2Instantiate</code> fails with a fatal log message
"undefined symbol: _Py_NoneStruct". Without PYTHONHOME the interpreter takes its stdlib from
the first <code>python3</code> on PATH, which fails if that is a different installation.
PYTHONPATH is not needed.</li>
<li><b>Windows</b>: <code>binaries/win64</code> is pythonfmu's own DLL (no status shim):
the Python installation must be on PATH, and a failure is reported as fmi2Discard from
fmi2DoStep instead of fmi2Error. Untested by this project.</li>
<li>No macOS binary.</li>
</ul>
"""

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
<li>pythonfmu 0.7.0's Linux library, if still loaded when the process exits (always the first
one a process loads), releases freed memory a second time there (a rare abort after all work
is done, "corrupted double-linked list"); the status shim releases that state first, so
importers need not do anything.</li>
<li>The thesis preset reproduces Tables 4.2/4.4 as printed; it is <b>not</b> physically
interpretable (MODEL.md &sect;1.6, &sect;2.4, &sect;6).</li>
</ul>
"""


# --------------------------------------------------------------------------- helpers
def _e(x: object) -> str:
    return html.escape(str(x))


def _table(head: tuple[str, ...], rows: list[tuple[object, ...]]) -> str:
    th = "".join(f"<th>{h}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table border='1' cellspacing='0' cellpadding='3'><tr>{th}</tr>{body}</table>"


def _docstring_html(doc: str) -> str:
    """Render a docstring: paragraphs, ``code`` spans and ``::`` literal blocks."""
    out = []
    literal_next = False
    for block in re.split(r"\n\s*\n", inspect.cleandoc(doc)):
        if literal_next:
            out.append(f"<pre>{_e(inspect.cleandoc(block))}</pre>")
            literal_next = False
            continue
        text = block.strip()
        if text.endswith("::"):
            literal_next = True
            text = text[:-1]
        escaped = re.sub(r"``(.+?)``", r"<code>\1</code>", _e(" ".join(text.split())))
        out.append(f"<p>{escaped}</p>")
    return "".join(out)


_READABLE = (
    (re.compile(r"\b(?:p|g|c|self|math)\."), ""),
    (re.compile(r"\s*\*\*\s*"), "^"),
    (re.compile(r"\s*\*\s*"), "·"),
)


def _readable(code: str) -> str:
    """A Python expression in the notation of the docstrings: K_1·(K_2 + Dp), sqrt(...)."""
    for pattern, replacement in _READABLE:
        code = pattern.sub(replacement, code)
    return code


def _python(obj: Any) -> Any:
    """The Python-source version of a module, class or function (not its compiled twin)."""
    if isinstance(obj, ModuleType):
        return native.python_module(obj)
    return getattr(native.python_module(sys.modules[obj.__module__]), obj.__qualname__)


def _readable_body(obj: Callable) -> str:
    """The statements of a function or ``__init__`` in readable notation, comments kept."""
    obj = _python(obj)
    target = obj.__init__ if inspect.isclass(obj) else obj
    lines, _ = inspect.getsourcelines(target)
    source = inspect.cleandoc("".join(lines))
    body = re.split(r"\)\s*(?:->[^:\n]*)?:\n", source, maxsplit=1)[1]
    out = []
    for line in inspect.cleandoc(body).splitlines():
        code, _, comment = line.partition("#")
        if '"""' in line or not line.strip() or re.fullmatch(r"\s*\w+: float\s*", code):
            continue  # docstrings, blank lines, declarations for the compiled module
        indent = line[: len(line) - len(line.lstrip())]
        text = _readable(code.strip())
        if re.fullmatch(r"(\w+) = \1", text):
            continue  # attribute copies such as self.T_p = T_p
        comment = f"# {comment.strip()}" if comment.strip() else ""
        out.append(indent + "  ".join(part for part in (text, comment) if part))
    return "\n".join(out)


def _signature(obj: Callable) -> str:
    obj = _python(obj)
    target = obj.__init__ if inspect.isclass(obj) else obj
    params = [p for p in inspect.signature(target).parameters if p != "self"]
    return f"{obj.__name__}({', '.join(params)})"


# --------------------------------------------------------------------------- sections
def _equations(spec: FmuSpec) -> str:
    parts = [
        "<p>The functions below are the physics this FMU runs (it carries its own copy of "
        "<code>fmus/physics</code> under <code>resources/</code>); each states its equation "
        "with the thesis equation number and the MODEL.md tag (B1, S3, E1, ...). The complete "
        "source is in the appendix.</p>"
    ]
    for module, names in EQUATIONS[spec.name]:
        short = module.__name__.split(".")[-1]
        # Docstrings from the Python modules: the compiled twins are built without them.
        summary = inspect.getdoc(_python(module)).splitlines()[0]
        parts.append(f"<h3>{_e(short)}: {_e(summary)}</h3><dl>")
        for name in names:
            obj = getattr(module, name)
            parts.append(f"<dt><code>{_e(_signature(obj))}</code></dt>")
            parts.append(f"<dd>{_docstring_html(inspect.getdoc(_python(obj)) or '')}</dd>")
            if obj is engine.EngineTerms:
                parts.append(
                    "<dd><p>Per-cylinder sums (gas torque and the friction terms), transcribed "
                    "from the code (<code>·</code> = product, <code>^</code> = power, Python "
                    "operator precedence; "
                    "<code>Dp</code> = |p - p_amb|, <code>w</code> = |&theta;&#775;|):</p>"
                    f"<pre>{_e(_readable_body(obj))}</pre></dd>"
                )
        parts.append("</dl>")
    return "".join(parts)


def _feeder(spec: FmuSpec, input_name: str) -> list[str]:
    """'Model N: FMU.var' for every model in which another member outputs ``input_name``."""
    out = []
    for n, members in SYSTEMS.items():
        if spec.name not in members:
            continue
        for other in members:
            var = SPECS[other].by_name.get(input_name)
            if other != spec.name and var is not None and var.kind == "output":
                out.append(f"Model {n}: {other}.{input_name}")
    return out


def _consumers(spec: FmuSpec, output_name: str) -> list[str]:
    out = []
    for n, members in SYSTEMS.items():
        if spec.name not in members:
            continue
        for other in members:
            var = SPECS[other].by_name.get(output_name)
            if other != spec.name and var is not None and var.kind == "input":
                out.append(f"Model {n}: {other}.{output_name}")
    return out


def _loops(spec: FmuSpec) -> list[tuple[int, str]]:
    """Algebraic loops through this FMU: output -> input pairs that both feed through."""
    loops = []
    for n, members in SYSTEMS.items():
        if spec.name not in members:
            continue
        for out_var in spec.of_kind("output"):
            for other in members:
                o = SPECS[other]
                target = o.by_name.get(out_var.name)
                if other == spec.name or target is None or target.kind != "input":
                    continue
                for back in o.of_kind("output"):
                    mine = spec.by_name.get(back.name)
                    if (
                        out_var.name not in back.depends_on
                        or mine is None
                        or mine.kind != "input"
                        or back.name not in out_var.depends_on
                    ):
                        continue
                    loops.append(
                        (
                            n,
                            f"{spec.name}.{out_var.name} → {other}.{out_var.name} → "
                            f"{other}.{back.name} → {spec.name}.{back.name} → "
                            f"{spec.name}.{out_var.name}",
                        )
                    )
    return loops


def loop_gain_model2(SOC: float | None = None) -> float:
    """|dU_b/dI · dI/dU_b| = R_0(SOC)/(R_em + kappa_em·K_g·0) at standstill, physical defaults.

    ``SOC`` defaults to the battery's ``SOC_0``.  (V_c = R_1·I_avg does not feed through.)
    """
    d = physical_defaults()
    bat = SimpleNamespace(**d["Battery"])
    st = SimpleNamespace(**d["StarterMotor2"])
    soc = bat.SOC_0 if SOC is None else SOC
    return battery.R_0(soc, bat) / starter.circuit_resistance_model2(0.0, st)


def _how_to_use(spec: FmuSpec, defaults: dict, preset: dict) -> str:
    parts = [f"<h2>How to use {_e(spec.name)}.fmu</h2>", REQUIREMENTS]

    members = [f"Model {n}" for n, m in SYSTEMS.items() if spec.name in m]
    parts.append("<h3>Inputs to connect</h3>")
    parts.append(
        f"<p>{_e(spec.name)} belongs to {' and '.join(members)} (MODEL.md &sect;A). Connect "
        "every input; an unconnected input keeps its start value 0.</p>"
    )
    parts.append(
        _table(
            ("input", "unit", "connect from", "description"),
            [
                (v.name, v.unit, "; ".join(_feeder(spec, v.name)) or "-", v.description)
                for v in spec.of_kind("input")
            ],
        )
    )
    parts.append("<h3>Outputs</h3>")
    parts.append(
        _table(
            ("output", "unit", "direct feedthrough from", "feeds", "description"),
            [
                (
                    v.name,
                    v.unit,
                    ", ".join(v.depends_on) or "none (a state or a function of states)",
                    "; ".join(_consumers(spec, v.name)) or "- (monitoring)",
                    v.description,
                )
                for v in spec.of_kind("output")
            ],
        )
    )
    loops = _loops(spec)
    if loops:
        items = "".join(f"<li>Model {n}: {_e(text)}</li>" for n, text in loops)
        parts.append(
            "<p><b>Algebraic loop.</b> Every link of the following cycle has direct "
            f"feedthrough (declared in <code>&lt;ModelStructure&gt;</code>):</p><ul>{items}</ul>"
            "<p>Its gain R_0/(R_em + kappa_em&middot;K_g&middot;&omega;) at standstill is "
            f"{loop_gain_model2():.2f} with the physical defaults at SOC_0 = "
            f"{physical_defaults()['Battery']['SOC_0']:g} ({loop_gain_model2(1.0):.2f} at full "
            "charge) and falls as the engine speeds up. A master must solve the loop at each "
            "communication point (the FMUs recompute fed-through outputs after fmi2SetReal, "
            "without stepping); a Jacobi master that just uses last step's values gets the "
            "inrush visibly wrong.</p>"
        )
    parts.append("<h3>Parameters and start values</h3>")
    parts.append(
        "<p>The start values in modelDescription.xml are the <b>physical defaults</b> "
        "(<code>fmus/parameters/physical_defaults.json</code>, MODEL.md &sect;1.5, &sect;2.3, "
        "&sect;3.1, &sect;3.6): with them the model cranks realistically. Names and units are "
        "those of the table below (SI). <i>tunable</i> parameters are the thesis's fit "
        "parameters and may also be changed between steps; <i>fixed</i> ones must be set "
        "before fmi2ExitInitializationMode. Values outside min/max make the next call return "
        "fmi2Error with a message naming the parameter.</p>"
    )
    fit = [v for v in spec.of_kind("parameter") if v.tunable]
    parts.append(f"<p>Fit parameters: {', '.join(f'<code>{_e(v.name)}</code>' for v in fit)}.</p>")
    if preset:
        rows = [
            (name, spec.by_name[name].unit, defaults.get(name, ""), value)
            for name, value in preset.items()
        ]
        parts.append(
            "<p>The <b>thesis preset</b> (<code>fmus/parameters/thesis_preset.json</code>, "
            "Tables 4.2/4.4 as printed, not physically interpretable) changes these "
            "parameters; set them (fmi2SetReal by name/value reference, before "
            "fmi2ExitInitializationMode) to reproduce the thesis's runs:</p>"
        )
        parts.append(_table(("parameter", "unit", "physical default", "thesis preset"), rows))
        parts.append(
            "<p>The same values in the package's parameter-file format "
            "(<code>{FMU name: {parameter: value}}</code>):</p>"
            f"<pre>{_e(json.dumps({spec.name: preset}, indent=2))}</pre>"
        )
    else:
        parts.append("<p>The thesis preset does not change this FMU.</p>")

    states = [v for v in spec.variables if v.is_state]
    temperature_state = any(v.unit == "K" for v in states)
    initial = [
        v
        for v in spec.of_kind("parameter")
        if "t = 0" in v.description or (v.name == "T_amb" and temperature_state)
    ]
    parts.append("<h3>Initial state and stepping</h3><ul>")
    if states:
        parts.append(
            f"<li>States: {', '.join(f'<code>{_e(v.name)}</code>' for v in states)}; their "
            "values "
            "at t = 0 follow from the parameters "
            + ", ".join(
                f"<code>{_e(v.name)}</code> = {_e(defaults.get(v.name))}"
                + ("" if v.unit == "1" else f" {_e(v.unit)}")
                for v in initial
            )
            + ".</li>"
        )
        parts.append(
            "<li>The states are integrated inside fmi2DoStep with an embedded RK5(4) method "
            "(parameters <code>rtol</code>, <code>h_max</code>), so accuracy does not depend "
            "on the communication step; any step size is accepted "
            "(canHandleVariableCommunicationStepSize).</li>"
        )
    else:
        parts.append("<li>No states: the outputs are algebraic functions of the inputs.</li>")
    parts.append(
        f"<li>DefaultExperiment: 0 to {spec.stop_time:g} s, step {spec.step_size:g} s. Inputs "
        "are held constant over a step (no input interpolation).</li>"
        "<li>fmi2GetFMUstate/SetFMUstate and (de)serialization restore a run bit for bit "
        "(rollback, checkpoints); fmi2Reset starts over with the start values.</li>"
        "<li>Errors (bad parameter, empty battery, diverging state): fmi2Error with a log "
        "message on Linux, the instance stays usable for fmi2Reset/fmi2SetFMUstate; on Windows "
        "fmi2Discard.</li></ul>"
    )
    return "".join(parts)


def _variables_table(spec: FmuSpec, defaults: dict) -> str:
    rows = []
    for v in spec.variables:
        variability = "tunable" if v.tunable else ("fixed" if v.kind == "parameter" else "")
        rows.append(
            (
                v.name,
                v.kind,
                variability,
                v.unit,
                "" if v.lo is None else f"{'>' if v.lo_open else '>='} {v.lo:g}",
                "" if v.hi is None else f"<= {v.hi:g}",
                defaults.get(v.name, ""),
                ", ".join(v.depends_on),
                v.description,
            )
        )
    head = (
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
    return _table(head, rows)


def _physics_source(modules: tuple[ModuleType, ...]) -> str:
    parts = []
    for module in modules:
        parts.append(
            f"<details><summary>{_e(module.__name__.split('.')[-1])}.py</summary>"
            f"<pre>{_e(inspect.getsource(_python(module)))}</pre></details>"
        )
    return "".join(parts)


FMI3_NOTE = """<p><b>This is the FMI 3.0 Co-Simulation build</b> (pythonfmu3), of the same
slave, physics and variables as the FMI 2.0 build this page was first written for: read
fmi2SetReal/GetReal as fmi3SetFloat64/GetFloat64, Integer as Int32, and fmi2X as fmi3X. What
differs: the binaries are <code>binaries/x86_64-linux</code> and
<code>binaries/x86_64-windows</code>, pythonfmu3's own, with no status shim; the independent
variable <code>time</code> is added (value reference after the others). A failed step (empty
battery, diverging state) returns fmi3Error from fmi3DoStep with a log message. A bad parameter
is logged with status error when initialization ends, but pythonfmu3 cannot return an error
from fmi3ExitInitializationMode (a Python exception there would be fmi3Fatal): the first
fmi3DoStep returns fmi3Error with the same message.</p>"""


def render(spec: FmuSpec, fmi: int = 2) -> str:
    """The complete HTML page for one FMU (of its FMI `fmi` build, 2 or 3)."""
    defaults = physical_defaults()[spec.name]
    preset = thesis_preset().get(spec.name, {})
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{spec.name}</title></head><body>
<h1>{spec.name}</h1>
<p>{_e(spec.description)}</p>
<p>From Andersson, <i>Modelling of Cranking Behaviour in Heavy Duty Truck Engines</i>
(Link&ouml;ping 2014) and the project's equation-level specification MODEL.md.</p>
{FMI3_NOTE if fmi == 3 else ""}
<p>Contents: <a href="#use">how to use</a> &middot; <a href="#equations">equations</a>
&middot; <a href="#variables">variables</a> &middot; <a href="#notes">conventions and errata</a>
&middot; <a href="#source">source</a></p>
<div id="use">{_how_to_use(spec, defaults, preset)}</div>
<h2 id="equations">Equations</h2>
{_equations(spec)}
<h2 id="variables">Variables</h2>
{_variables_table(spec, defaults)}
<div id="notes">{NOTES}</div>
<h2 id="source">Appendix: the physics source this FMU runs</h2>
{_physics_source(PHYSICS[spec.name])}
</body></html>
"""
