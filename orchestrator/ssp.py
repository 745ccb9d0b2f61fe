"""SSP 1.0 archives (.ssp): the system as a standard file that other tools can open.

`write_ssp` stores a `System` as a zip with `SystemStructure.ssd` and the FMUs under
`resources/`. The SSD lists every component with its connectors (the FMU's inputs, outputs and
parameters, typed), the connections, and the component's parameter values as an inline
ParameterBinding holding an ssv:ParameterSet. Parameter values are written in the FMU
variable's declared type, so they read back as the same Python values. fmpy's
`fmpy.ssp.ssd.read_ssd` validates and reads the result.

`read_ssp` extracts the archive once into a cache directory keyed by the archive's content
hash and returns a `System` whose components point at the extracted FMUs. It reads inline and
referenced (.ssv) parameter bindings; it rejects, rather than silently
ignores, what the master cannot honour (nested systems, connection transformations,
connections to system-level connectors, parameter prefixes and mappings). The DefaultExperiment
(startTime, stopTime) is read and written as `System.experiment`.
"""

from __future__ import annotations

import hashlib
import shutil
import tempfile
import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Iterable
from pathlib import Path

from fmpy import read_model_description

from .archive import inspect_fmu
from .errors import ConfigurationError, not_a_file
from .fmi_types import KINDS
from .system import Component, Connection, Experiment, ParameterValue, System

SSD = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
NS = {"ssd": SSD, "ssc": SSC, "ssv": SSV}
FMU_TYPE = "application/x-fmu-sharedlibrary"
CONNECTOR_KINDS = ("input", "output", "parameter", "calculatedParameter")
VALUE_TYPES = ("Real", "Integer", "Boolean", "String")


def _ssp_type(fmi_type: str, connector: bool = True) -> str | None:
    """The SSP 1.0 type of an FMI 2 or 3 variable (Float64 -> Real, Int8 -> Integer, ...);
    None where SSP 1.0 cannot state it here: a Binary, an Enumeration's connector (it would
    name its type). An Enumeration's parameter value is bound as its Integer."""
    if fmi_type == "Binary" or (connector and fmi_type == "Enumeration"):
        return None
    return KINDS.get(fmi_type)


for _prefix, _uri in NS.items():
    ET.register_namespace(_prefix, _uri)


def _q(ns: str, tag: str) -> str:
    return f"{{{NS[ns]}}}{tag}"


def _format(kind: str, value: ParameterValue) -> str:
    if kind == "Real":
        return repr(float(value))
    if kind == "Integer":
        return str(int(value))
    if kind == "Boolean":
        return "true" if value else "false"
    return str(value)


def _parse(kind: str, text: str) -> ParameterValue:
    if kind == "Real":
        return float(text)
    if kind == "Integer":
        return int(text)
    if kind == "Boolean":
        return text.strip() in ("true", "1")
    return text


def write_ssp(path: str | Path, system: System) -> Path:
    """Write `system` as an SSP 1.0 archive at `path`; returns the path.

    Each distinct FMU file is stored once, as resources/<file name> (two different files with
    the same name get a numeric suffix). Parameter names are checked against the FMUs.
    """
    path = Path(path)
    sources: dict[Path, str] = {}
    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=system.name)
    xsystem = ET.SubElement(root, _q("ssd", "System"), name=system.name)
    elements = ET.SubElement(xsystem, _q("ssd", "Elements"))
    for component in system.components:
        fmu = component.fmu.resolve()
        if fmu not in sources:
            name = fmu.name
            while f"resources/{name}" in sources.values():
                name = f"{fmu.stem}_{len(sources)}{fmu.suffix}"
            sources[fmu] = f"resources/{name}"
        _write_component(elements, component, sources[fmu], system.name)
    if system.connections:
        connections = ET.SubElement(xsystem, _q("ssd", "Connections"))
        for c in system.connections:
            ET.SubElement(
                connections,
                _q("ssd", "Connection"),
                startElement=c.src,
                startConnector=c.src_var,
                endElement=c.dst,
                endConnector=c.dst_var,
            )
    times = {"startTime": system.experiment.start, "stopTime": system.experiment.stop}
    if any(v is not None for v in times.values()):
        ET.SubElement(
            root,
            _q("ssd", "DefaultExperiment"),
            {k: repr(float(v)) for k, v in times.items() if v is not None},
        )
    ET.indent(root)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(
            "SystemStructure.ssd", ET.tostring(root, encoding="UTF-8", xml_declaration=True)
        )
        for fmu, arcname in sources.items():
            zf.write(fmu, arcname)
    return path


def _write_component(
    elements: ET.Element, component: Component, source: str, set_name: str
) -> None:
    md = read_model_description(str(component.fmu), validate=False)
    variables = {v.name: v for v in md.modelVariables}
    xcomponent = ET.SubElement(
        elements, _q("ssd", "Component"), name=component.name, type=FMU_TYPE, source=source
    )
    connectors = ET.SubElement(xcomponent, _q("ssd", "Connectors"))
    for v in md.modelVariables:
        if v.causality in CONNECTOR_KINDS and (ssp_type := _ssp_type(v.type)):
            connector = ET.SubElement(
                connectors, _q("ssd", "Connector"), name=v.name, kind=v.causality
            )
            ET.SubElement(connector, _q("ssc", ssp_type))
    if not component.parameters:
        return
    bindings = ET.SubElement(xcomponent, _q("ssd", "ParameterBindings"))
    binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
    values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
    # All components' sets share the system's name: tools that apply bindings only by set name
    # (ecospy: init(parameter_set=...)) then apply every component's values with one name.
    pset = ET.SubElement(values, _q("ssv", "ParameterSet"), version="1.0", name=set_name)
    parameters = ET.SubElement(pset, _q("ssv", "Parameters"))
    for name, value in component.parameters.items():
        variable = variables.get(name)
        ssp_type = None if variable is None else _ssp_type(variable.type, connector=False)
        if ssp_type is None:
            raise ConfigurationError(
                f"component {component.name!r}: parameter {name!r} is not a Real, Integer, "
                f"Boolean or String variable of {component.fmu.name}"
            )
        parameter = ET.SubElement(parameters, _q("ssv", "Parameter"), name=name)
        ET.SubElement(parameter, _q("ssv", ssp_type), value=_format(ssp_type, value))


def default_cache_dir() -> Path:
    return Path(tempfile.gettempdir()) / "orchestrator-ssp"


def read_ssp(path: str | Path, cache_dir: str | Path | None = None) -> System:
    """Read an SSP archive; its FMUs are extracted to `cache_dir` (once per archive content)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigurationError(f"SSP {path}: {not_a_file(path)}")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    target = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = target / f"{path.stem}-{digest}"
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise ConfigurationError(
            f"SSP {path}: not a readable zip archive ({path.stat().st_size} bytes; {e})"
        ) from None
    with zf:
        names = set(zf.namelist())
        if "SystemStructure.ssd" not in names:
            raise ConfigurationError(f"{path}: no SystemStructure.ssd")
        root = _parse_xml(path, "SystemStructure.ssd", zf)
        if not target.is_dir():
            _extract_atomically(zf, target)
        xsystem = root.find("ssd:System", NS)
        if xsystem is None:
            raise ConfigurationError(f"{path}: SystemStructure.ssd has no System")
        if xsystem.find("ssd:Elements/ssd:System", NS) is not None:
            raise ConfigurationError(f"{path}: nested systems are not supported")
        components = [
            _read_component(path, zf, names, target, x)
            for x in xsystem.findall("ssd:Elements/ssd:Component", NS)
        ]
    connections = []
    for x in xsystem.findall("ssd:Connections/ssd:Connection", NS):
        if x.get("startElement") is None or x.get("endElement") is None:
            raise ConfigurationError(f"{path}: connections to system connectors are not supported")
        if any(child.tag.endswith("Transformation") for child in x):
            raise ConfigurationError(
                f"{path}: connection {x.get('startElement')}.{x.get('startConnector')} -> "
                f"{x.get('endElement')}.{x.get('endConnector')} has a transformation; "
                "not supported"
            )
        connections.append(
            Connection(
                x.get("startElement"),
                x.get("startConnector"),
                x.get("endElement"),
                x.get("endConnector"),
            )
        )
    name = root.get("name") or xsystem.get("name") or path.stem
    return System(name, components, connections, _read_experiment(path, root))


def _read_experiment(path: Path, root: ET.Element) -> Experiment:
    """startTime/stopTime of the SSD's DefaultExperiment (SSP 1.0 has no step or tolerance)."""
    x = root.find("ssd:DefaultExperiment", NS)
    if x is None:
        return Experiment()
    times = {}
    for attribute in ("startTime", "stopTime"):
        text = x.get(attribute)
        try:
            times[attribute] = None if text is None else float(text)
        except ValueError:
            raise ConfigurationError(
                f"{path}: DefaultExperiment {attribute}={text!r} is not a number"
            ) from None
    try:
        return Experiment(times["startTime"], times["stopTime"])
    except ConfigurationError as e:
        raise ConfigurationError(f"{path}: {e}") from None


def _parse_xml(path: Path, member: str, zf: zipfile.ZipFile) -> ET.Element:
    """Parse one XML member of the archive; damage becomes a one-line ConfigurationError."""
    try:
        return ET.fromstring(zf.read(member))
    except ET.ParseError as e:
        raise ConfigurationError(f"{path}: {member} is not well-formed XML ({e})") from None
    except (zipfile.BadZipFile, OSError, EOFError) as e:
        raise ConfigurationError(f"{path}: {member} cannot be read ({e})") from None


def _extract_atomically(zf: zipfile.ZipFile, target: Path) -> None:
    """Extract to a private directory and rename it into place: safe with parallel readers."""
    target.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=target.name + ".", dir=target.parent))
    try:
        zf.extractall(scratch)
    except Exception as e:  # zlib.error, BadZipFile, OSError on a damaged member
        shutil.rmtree(scratch, ignore_errors=True)
        raise ConfigurationError(
            f"{zf.filename}: the archive cannot be extracted ({type(e).__name__}: {e})"
        ) from None
    try:
        scratch.rename(target)
    except OSError:  # another process was faster
        shutil.rmtree(scratch, ignore_errors=True)


def _read_component(
    path: Path, zf: zipfile.ZipFile, names: set[str], target: Path, x: ET.Element
) -> Component:
    name = x.get("name")
    kind = x.get("type", FMU_TYPE)
    if kind != FMU_TYPE:
        raise ConfigurationError(f"{path}: component {name!r} has type {kind!r}, not an FMU")
    source = x.get("source", "")
    if source in names:
        fmu = target / source
        # The archive only: the model description's rules are the master's (options.validate).
        inspect_fmu(fmu, f"{path}: component {name!r} ({source})", validate=False)
    else:
        fmu = (path.parent / source).resolve()
        if not fmu.is_file():
            raise ConfigurationError(f"{path}: component {name!r}: source {source!r} not found")
    parameters: dict[str, ParameterValue] = {}
    for binding in x.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        if binding.get("prefix") or binding.find("ssd:ParameterMapping", NS) is not None:
            raise ConfigurationError(
                f"{path}: component {name!r}: parameter prefixes and mappings are not supported"
            )
        if binding.get("source"):
            source = binding.get("source")
            if source not in names:
                raise ConfigurationError(
                    f"{path}: component {name!r}: parameter binding source {source!r} is not "
                    "in the archive"
                )
            sets: Iterable[ET.Element] = [_parse_xml(path, source, zf)]
        else:
            sets = binding.findall("ssd:ParameterValues/ssv:ParameterSet", NS)
        for pset in sets:
            for p in pset.findall("ssv:Parameters/ssv:Parameter", NS):
                pname = p.get("name", "")
                for kind_ in VALUE_TYPES:
                    value = p.find(f"ssv:{kind_}", NS)
                    if value is not None:
                        text = value.get("value", "")
                        try:
                            parameters[pname] = _parse(kind_, text)
                        except ValueError:
                            raise ConfigurationError(
                                f"{path}: component {name!r}: parameter {pname!r} = {text!r} "
                                f"is not a valid {kind_}"
                            ) from None
                        break
    return Component(name, fmu, parameters)
