"""SSP 1.0 (System Structure and Parameterization): export a system to other FMI tools, import theirs.

``export_ssp(structure, out)`` writes a validated :class:`~orchestrator.structure.SystemStructure` as an
``.ssp`` archive: ``SystemStructure.ssd`` (components, their connectors with units, connections, the
default experiment), every FMU under ``resources/`` and one parameter file per instance
(``resources/<element>.ssv``, ParameterSet ``initialValues``) holding every parameter of that instance
with the value the run uses (the FMU's default where the scenario sets none) and the start values of its
unconnected inputs. ``export_scenario(path, out)`` does the same for a scenario file (through
``orchestrator.api.prepare_system``). The result is valid against the SSP 1.0 schemas that FMPy ships
(``validate_ssp`` checks an archive) and kept to what libcosim, ecos and FMPy's reader all read:

* no system-level connectors (libcosim and ecos reject connections without start/end element);
* parameter values in ``.ssv`` files referenced from the SSD (FMPy's SSP reader ignores inline ones),
  one ParameterSet name for all (ecos applies the set named at ``init``: ``initialValues``, its examples'
  convention; libcosim applies the first set of each component);
* the base step as the OSP annotation ``osp:FixedStepAlgorithm baseStepSize`` (libcosim reads it; ecos
  takes its step from the caller; ``numWorkerThreads="1"`` when every FMU is a pythonfmu FMU), a component
  stepping slower than the base step as ``osp:StepSizeHint`` (libcosim only: the export warns that ecos
  would step it every base step);
* a unit conversion on a connection as ``ssc:LinearTransformation`` (neither tool converts units);
* element names that are C identifiers (libcosim accepts nothing else), see below.

Element names: libcosim requires ``[A-Za-z_][A-Za-z0-9_]*``, our instance names are dotted
(``leader.engine``). The mapping is ``.`` <-> ``__``: ``leader.engine`` is ``leader__engine`` and back.
It is one-to-one on the names it accepts: dot-separated parts of ASCII letters, digits and single
underscores, not starting or ending with an underscore, the first part starting with a letter; exporting
any other name is an error naming it. Importing decodes an element name the same way when the result is
such a name, and keeps it as it is otherwise (``Engine_1`` stays ``Engine_1``).

What SSP cannot carry: timed events of the orchestrator (``[[events]]`` of a scenario). The export warns,
lists them in the SSD's ``org.traverse`` annotation, and another tool runs without them; the leader's
schedule and way points are FMU String parameters and do travel.

``import_ssp(path)`` reads an ``.ssp`` archive, an unpacked SSP directory or a ``.ssd`` file, ours or
another tool's, into a validated SystemStructure plus the experiment (start, stop, step), ready for
:class:`~orchestrator.simulation.Simulation`. It supports FMI 2.0 co-simulation FMU components in one
flat system, connections between them (a ``LinearTransformation`` only where it is the unit conversion
the FMUs' units give), component and system-level parameter bindings (``.ssv`` files or inline;
system-level names are hierarchical, ``<element>.<variable>``, and take precedence), ``ssd:Units``,
the OSP step annotations, and ignores geometry and foreign annotations. Anything else (nested systems,
system connectors, signal dictionaries, parameter mappings, referenced SSDs, non-file URIs, mapping
transformations, SSP 2.0) is an :class:`SspError` listing every such element with file and line.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import re
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlparse

from .errors import OrchestratorError
from .structure import Component, Connection, SystemStructure, build_structure

_LOG = logging.getLogger("traverse.ssp")

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "ssm": "http://ssp-standard.org/SSP1/SystemStructureParameterMapping",
    "ssb": "http://ssp-standard.org/SSP1/SystemStructureSignalDictionary",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
TRAVERSE_NS = "urn:traverse:ssp:1"
ANNOTATION_TYPE = "org.traverse"
OSP_ANNOTATION_TYPE = "com.opensimulationplatform"
PARAMETER_SET = "initialValues"
SSD_NAME = "SystemStructure.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
_SSV_TYPE = "application/x-ssp-parameter-set"
_BASE_UNITS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_PART = r"[A-Za-z0-9]+(?:_[A-Za-z0-9]+)*"
_NAME_RE = re.compile(rf"[A-Za-z][A-Za-z0-9]*(?:_[A-Za-z0-9]+)*(?:\.{_PART})*")
_NS_PER_S = 1_000_000_000


class SspError(OrchestratorError, ValueError):
    """An SSP cannot be written or read; ``problems`` lists every problem with its file (and line)."""

    def __init__(self, problems: list[str], what: str = "SSP"):
        problems = list(problems)
        super().__init__(f"{len(problems)} problem(s) with the {what}:\n  " + "\n  ".join(problems),
                         problems=problems)


# ------------------------------------------------------------------------------------------------------
# names


def ssp_name(name: str) -> str:
    """Our instance name -> its SSP element name (``leader.engine`` -> ``leader__engine``)."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise SspError([f"instance name {name!r} has no SSP element name: libcosim accepts only C identifiers, "
                        f"and the mapping '.' -> '__' needs dot-separated parts of ASCII letters, digits and "
                        f"single underscores, neither starting nor ending with '_', the first starting with a "
                        f"letter (rename the vehicle or component)"], what="export")
    return name.replace(".", "__")


def instance_name(element: str) -> str:
    """An SSP element name -> our instance name: the inverse of :func:`ssp_name` where it applies."""
    decoded = element.replace("__", ".")
    return decoded if _NAME_RE.fullmatch(decoded) and ssp_name(decoded) == element else element


# ------------------------------------------------------------------------------------------------------
# export


@dataclass(frozen=True)
class SspExport:
    """What ``export_ssp`` wrote: the archive, the element name of each instance, and its warnings."""

    path: Path
    elements: Mapping[str, str]  # instance name -> SSP element name
    warnings: tuple[str, ...] = ()


def _num(value: float) -> str:
    return repr(float(value))


def _xml_value(var, value, where: str) -> tuple[str, str]:
    """(ssv type element, value text) of a parameter value for the variable ``var``."""
    kind = var.type
    if kind == "Real":
        v = float(value)
        if not math.isfinite(v):
            raise SspError([f"{where}: {var.name} = {value!r}: SSP values must be finite numbers"], what="export")
        return "Real", _num(v)
    if kind in ("Integer", "Enumeration"):
        return "Integer", str(int(value))
    if kind == "Boolean":
        if isinstance(value, str):
            value = value.strip().lower() in ("true", "1")
        return "Boolean", "true" if value else "false"
    return "String", str(value)


def _effective_values(component: Component, info) -> list[tuple[Any, Any]]:
    """(variable, value) of every settable parameter (scenario value, else the FMU's start), then the start
    values of inputs."""
    out = []
    for var in info.parameters:
        if var.variability == "constant":
            continue
        if var.name in component.parameters:
            out.append((var, component.parameters[var.name]))
        elif var.start is not None:
            out.append((var, var.start))
    for name, value in component.start_values.items():
        out.append((info.variables[name], value))
    return out


def _ssv_document(values, where: str) -> bytes:
    from lxml import etree

    root = etree.Element(f"{{{NS['ssv']}}}ParameterSet", nsmap={"ssv": NS["ssv"]}, version="1.0",
                         name=PARAMETER_SET)
    params = etree.SubElement(root, f"{{{NS['ssv']}}}Parameters")
    for var, value in values:
        kind, text = _xml_value(var, value, where)
        p = etree.SubElement(params, f"{{{NS['ssv']}}}Parameter", name=var.name)
        etree.SubElement(p, f"{{{NS['ssv']}}}{kind}", value=text)
    return etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True)


def _unit_table(structure: SystemStructure, warnings: list[str]) -> dict[str, Any]:
    """Unit name -> definition for every unit of a connector; a name two FMUs define differently, or one
    without base units, is left out (its connectors then carry no unit: SSP falls back to the FMU's)."""
    table: dict[str, Any] = {}
    dropped: set[str] = set()
    for c in structure.components:
        info = structure.fmus[c.name]
        for var in (*info.inputs, *info.outputs):
            if var.type != "Real" or not var.unit or var.unit in dropped:
                continue
            d = info.units.get(var.unit)
            if d is None or d.exponents is None:
                dropped.add(var.unit)
                table.pop(var.unit, None)
                continue
            known = table.get(var.unit)
            if known is not None and (known.exponents, known.factor, known.offset) != (d.exponents, d.factor, d.offset):
                warnings.append(f"unit {var.unit!r} is defined differently by two FMUs ({info.path.name} is one): "
                                f"the SSD gives its connectors no unit")
                dropped.add(var.unit)
                table.pop(var.unit, None)
                continue
            table[var.unit] = d
    return table


def export_ssp(structure: SystemStructure, out: str | Path, *, start: float = 0.0, stop: float | None = None,
               step: float | None = None, name: str = "system", description: str = "",
               output_interval: float | None = None, algorithm: str | None = None,
               source: str = "") -> SspExport:
    """Write ``structure`` as the SSP 1.0 archive ``out``; returns an :class:`SspExport`.

    ``start``/``stop`` go into the DefaultExperiment, ``step`` (the base step) into its OSP annotation;
    ``output_interval``, ``algorithm`` and ``source`` (the scenario) into the ``org.traverse`` annotation.
    Events of the structure cannot travel: they are listed there and warned about.
    """
    from lxml import etree

    if not isinstance(structure, SystemStructure):
        raise SspError([f"export_ssp: expected a SystemStructure (see build_structure), "
                        f"got {type(structure).__name__}"], what="export")
    out = Path(out)
    problems: list[str] = []
    warnings: list[str] = []
    elements: dict[str, str] = {}
    for c in structure.components:
        try:
            elements[c.name] = ssp_name(c.name)
        except SspError as exc:
            problems += exc.problems
    clashes = {}
    for inst, el in elements.items():
        clashes.setdefault(el.lower(), []).append(inst)
    for group in clashes.values():
        if len(group) > 1:  # archive member names of the .ssv files must not collide on any file system
            problems.append(f"instances {', '.join(map(repr, group))} differ only in letter case: rename one")
    if step is not None and stop is not None:
        # an archive whose experiment cannot be stepped to its end is refused here, not by the importer
        span, h = round((stop - start) * _NS_PER_S), round(step * _NS_PER_S)
        if h <= 0 or span <= 0 or span % h:
            problems.append(f"stop time {stop!r} s is not start {start!r} s plus a positive whole number of base "
                            f"steps of {step!r} s (--stop, or the scenario's simulation.stop and simulation.step)")
    if problems:
        raise SspError(problems, what="export")

    def q(prefix: str, tag: str) -> str:
        return f"{{{NS[prefix]}}}{tag}"

    root = etree.Element(q("ssd", "SystemStructureDescription"),
                         nsmap={k: NS[k] for k in ("ssd", "ssc", "ssv", "osp")},
                         version="1.0", name=name, generationTool="traverse (orchestrator.ssp)")
    system = etree.SubElement(root, q("ssd", "System"), name=name)
    if description:
        system.set("description", description)
    units = _unit_table(structure, warnings)
    members: dict[str, bytes | Path] = {}
    fmu_member: dict[Path, str] = {}
    used: set[str] = set()
    xml_elements = etree.SubElement(system, q("ssd", "Elements"))
    step_ns = None if step is None else round(step * _NS_PER_S)
    for c in structure.components:
        info = structure.fmus[c.name]
        key = info.path.resolve()
        if key not in fmu_member:
            stem, n = info.path.stem, 1
            member = f"resources/{stem}.fmu"
            while member.lower() in used:
                n += 1
                member = f"resources/{stem}_{n}.fmu"
            used.add(member.lower())
            fmu_member[key] = member
            members[member] = info.path
        el = elements[c.name]
        comp = etree.SubElement(xml_elements, q("ssd", "Component"), name=el, type=FMU_TYPE,
                                source=fmu_member[key], implementation="CoSimulation")
        conns = etree.SubElement(comp, q("ssd", "Connectors"))
        for var in (*info.inputs, *info.outputs):
            cn = etree.SubElement(conns, q("ssd", "Connector"), name=var.name, kind=var.causality)
            kind = "Integer" if var.type == "Enumeration" else var.type
            t = etree.SubElement(cn, q("ssc", kind))
            if kind == "Real" and var.unit in units:
                t.set("unit", var.unit)
        if not len(conns):
            comp.remove(conns)
        values = _effective_values(c, info)
        if values:
            ssv = f"resources/{el}.ssv"
            try:
                members[ssv] = _ssv_document(values, f"instance {c.name!r}")
            except SspError as exc:
                problems += exc.problems
            bindings = etree.SubElement(comp, q("ssd", "ParameterBindings"))
            etree.SubElement(bindings, q("ssd", "ParameterBinding"), source=ssv)
        if c.step_multiple != 1:
            if step is None:
                problems.append(f"instance {c.name!r}: step multiple {c.step_multiple} needs the base step (step=)")
            else:
                ann = etree.SubElement(etree.SubElement(comp, q("ssd", "Annotations")), q("ssc", "Annotation"),
                                       type=OSP_ANNOTATION_TYPE)
                etree.SubElement(ann, q("osp", "StepSizeHint"), value=_num(c.step_multiple * step_ns / _NS_PER_S))
                warnings.append(f"instance {c.name!r} steps every {c.step_multiple} base steps: written as "
                                f"osp:StepSizeHint, which libcosim reads and ecos ignores "
                                f"(ecos steps it every base step)")
    if structure.connections:
        xml_conns = etree.SubElement(system, q("ssd", "Connections"))
        for target, cn in structure.connections.items():
            (sc, sv), (tc, tv) = cn.source, target
            x = etree.SubElement(xml_conns, q("ssd", "Connection"), startElement=elements[sc], startConnector=sv,
                                 endElement=elements[tc], endConnector=tv)
            gain, offset = structure.conversions[target]
            if (gain, offset) != (1.0, 0.0):
                # the tools do not convert units themselves; both attributes, as ecos reads a missing one as 0
                etree.SubElement(x, q("ssc", "LinearTransformation"), factor=_num(gain), offset=_num(offset))
    if units:
        xml_units = etree.SubElement(root, q("ssd", "Units"))
        for uname in sorted(units):
            d = units[uname]
            u = etree.SubElement(xml_units, q("ssc", "Unit"), name=uname)
            attrs = {b: str(e) for b, e in zip(_BASE_UNITS, d.exponents) if e}
            if d.factor != 1.0:
                attrs["factor"] = _num(d.factor)
            if d.offset != 0.0:
                attrs["offset"] = _num(d.offset)
            etree.SubElement(u, q("ssc", "BaseUnit"), **attrs)
    exp = etree.SubElement(root, q("ssd", "DefaultExperiment"), startTime=_num(start))
    if stop is not None:
        exp.set("stopTime", _num(stop))
    if step is not None:
        ann = etree.SubElement(etree.SubElement(exp, q("ssd", "Annotations")), q("ssc", "Annotation"),
                               type=OSP_ANNOTATION_TYPE)
        alg = etree.SubElement(ann, q("osp", "Algorithm"))
        fsa = etree.SubElement(alg, q("osp", "FixedStepAlgorithm"), baseStepSize=_num(step))
        if all("pythonfmu" in structure.fmus[c.name].generation_tool.lower() for c in structure.components):
            # pythonfmu FMUs all run in the one Python interpreter of the host: libcosim's worker threads would
            # only contend for its lock (one thread measured 25 % faster on the paper's scenario)
            fsa.set("numWorkerThreads", "1")
    ann = etree.SubElement(etree.SubElement(root, q("ssd", "Annotations")), q("ssc", "Annotation"),
                           type=ANNOTATION_TYPE)
    info_el = etree.SubElement(ann, f"{{{TRAVERSE_NS}}}Export", nsmap={"traverse": TRAVERSE_NS},
                               nameMapping="instance names with '.' are element names with '__'")
    if source:
        info_el.set("scenario", source)
    if output_interval is not None:
        info_el.set("outputInterval", _num(output_interval))
    if algorithm:
        info_el.set("algorithm", algorithm)
    for ev in structure.events:
        etree.SubElement(info_el, f"{{{TRAVERSE_NS}}}DroppedEvent", time=_num(ev.time), target=".".join(ev.target),
                         value=str(ev.value))
    if structure.events:
        warnings.append(f"{len(structure.events)} timed event(s) cannot travel in SSP: they are listed in the "
                        f"org.traverse annotation and another tool runs without them")
    if problems:
        raise SspError(problems, what="export")
    members = {SSD_NAME: etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True), **members}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for member, content in members.items():
            zi = zipfile.ZipInfo(member, date_time=(1980, 1, 1, 0, 0, 0))
            zi.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(zi, content if isinstance(content, bytes) else Path(content).read_bytes())
    tmp.replace(out)
    for w in warnings:
        _LOG.warning("%s: %s", out, w)
    return SspExport(path=out, elements=dict(elements), warnings=tuple(warnings))


def export_scenario(scenario_path: str | Path, out: str | Path, *, overrides: Mapping[str, Any] | None = None,
                    stop: float | None = None, step: float | None = None, fmu_dir=None,
                    build_stale: bool = True) -> SspExport:
    """A scenario file (expanded as ``traverse run`` expands it) as an SSP archive."""
    from .api import prepare_system

    scenario, structure = prepare_system(scenario_path, step=step, overrides=overrides, fmu_dir=fmu_dir,
                                         build_stale=build_stale)
    return export_ssp(structure, out, start=scenario.start, stop=stop if stop is not None else scenario.stop,
                      step=scenario.step, name=Path(scenario.path).stem,
                      description=f"exported from {Path(scenario.path).name} by traverse",
                      output_interval=scenario.output_interval, algorithm=scenario.algorithm,
                      source=Path(scenario.path).name)


# ------------------------------------------------------------------------------------------------------
# schema validation


def _schema(name: str):
    import fmpy
    from lxml import etree

    return etree.XMLSchema(file=str(Path(fmpy.__file__).parent / "ssp" / "schema" / name))


def _schema_problems(doc, schema_file: str, label: str) -> list[str]:
    schema = _schema(schema_file)
    if schema.validate(doc):
        return []
    return [f"{label}:{e.line}: {e.message}" for e in schema.error_log]


def validate_ssp(path: str | Path) -> list[str]:
    """Schema problems of an SSP archive or directory: its SSD and every ``.ssv``/``.ssm``/``.ssb`` it holds
    (against the SSP 1.0 XSDs shipped with FMPy). An empty list means valid."""
    from lxml import etree

    schemas = {".ssd": "SystemStructureDescription.xsd", ".ssv": "SystemStructureParameterValues.xsd",
               ".ssm": "SystemStructureParameterMapping.xsd", ".ssb": "SystemStructureSignalDictionary.xsd"}
    path = Path(path)
    problems: list[str] = []
    if path.is_dir():
        items = [(str(p.relative_to(path)), p.read_bytes()) for p in sorted(path.rglob("*"))
                 if p.suffix in schemas and p.is_file()]
    else:
        with zipfile.ZipFile(path) as zf:
            items = [(n, zf.read(n)) for n in zf.namelist() if PurePosixPath(n).suffix in schemas]
    if not any(n == SSD_NAME for n, _ in items):
        problems.append(f"{path}: no {SSD_NAME} at the root")
    for member, data in items:
        try:
            doc = etree.fromstring(data)
        except etree.XMLSyntaxError as exc:
            problems.append(f"{path}/{member}: not well-formed XML ({' '.join(str(exc).split())})")
            continue
        problems += _schema_problems(doc, schemas[PurePosixPath(member).suffix], f"{path}/{member}")
    return problems


# ------------------------------------------------------------------------------------------------------
# import


@dataclass
class SspSystem:
    """An imported SSP: the experiment it describes, in the shape ``traverse run`` reads from a scenario.

    ``elements`` maps our instance names to the SSP element names. An archive is unpacked into a
    temporary folder that lives as long as this object (or until ``close``): the structure's FMU paths
    point into it.
    """

    path: Path
    name: str
    start: float
    stop: float | None
    step: float
    output_interval: float
    algorithm: str
    elements: Mapping[str, str]
    warnings: tuple[str, ...] = ()
    dropped_events: tuple[str, ...] = ()
    _workdir: Any = field(default=None, repr=False)

    def close(self) -> None:
        if self._workdir is not None:
            self._workdir.cleanup()
            self._workdir = None

    def __enter__(self) -> SspSystem:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _local(tag: str) -> tuple[str, str]:
    """(namespace prefix or URI, local name) of a Clark-notation tag."""
    if tag.startswith("{"):
        uri, local = tag[1:].split("}", 1)
        prefix = next((k for k, v in NS.items() if v == uri), uri)
        return prefix, local
    return "", tag


def _safe_extract(archive: Path, target: Path) -> None:
    with zipfile.ZipFile(archive) as zf:
        for member in zf.namelist():
            p = PurePosixPath(member)
            if p.is_absolute() or ".." in p.parts:
                raise SspError([f"{archive}: archive member {member!r} points outside the archive"], what="import")
        zf.extractall(target)


def _resolve_uri(uri: str, base: Path, where: str, problems: list[str]) -> Path | None:
    parsed = urlparse(uri)
    if parsed.scheme in ("", "file") and not (parsed.scheme == "" and parsed.netloc):
        p = Path(unquote(parsed.path))
        return p if p.is_absolute() else (base / p)
    problems.append(f"{where}: source {uri!r}: only relative paths and file: URIs are supported "
                    f"(not {parsed.scheme}:)")
    return None


def _line(el) -> str:
    return f":{el.sourceline}" if getattr(el, "sourceline", None) else ""


def _float_attr(el, name: str, where: str, problems: list[str]) -> float | None:
    text = el.get(name)
    if text is None:
        return None
    try:
        v = float(text)
    except ValueError:
        problems.append(f"{where}: {name}={text!r} is not a number")
        return None
    if not math.isfinite(v):
        problems.append(f"{where}: {name}={text!r} is not finite")
        return None
    return v


def _parameter_sets(binding, ssd_dir: Path, label: str, where: str, problems: list[str], show=str):
    """[(parameter name, ssv type, value text, unit, where)] of one ParameterBinding; ``show`` names a file
    for messages."""
    from lxml import etree

    for attr, supported in (("type", (_SSV_TYPE,)), ("sourceBase", ("SSD",))):
        value = binding.get(attr)
        if value is not None and value not in supported:
            problems.append(f"{where}: ParameterBinding {attr}={value!r} is not supported "
                            f"(supported: {', '.join(supported)})")
            return []
    if binding.find("ssd:ParameterMapping", NS) is not None:
        problems.append(f"{where}: ParameterBinding with a ParameterMapping is not supported (apply the mapping "
                        f"to the parameter names first)")
        return []
    source = binding.get("source")
    sets = []
    if source is not None:
        path = _resolve_uri(source, ssd_dir, where, problems)
        if path is None:
            return []
        if not path.is_file():
            problems.append(f"{where}: parameter file {source!r} not found ({path})")
            return []
        try:
            doc = etree.parse(str(path)).getroot()
        except etree.XMLSyntaxError as exc:
            problems.append(f"{show(path)}: not well-formed XML ({' '.join(str(exc).split())})")
            return []
        bad = _schema_problems(doc, "SystemStructureParameterValues.xsd", show(path))
        if bad:
            problems.extend(bad)
            return []
        sets.append((doc, show(path)))
    for ps in binding.findall("ssd:ParameterValues/ssv:ParameterSet", NS):
        sets.append((ps, label))
    out = []
    prefix = binding.get("prefix", "")
    for ps, file_label in sets:
        for p in ps.iterfind("ssv:Parameters/ssv:Parameter", NS):
            pwhere = f"{file_label}{_line(p)}: parameter {p.get('name')!r}"
            typed = [c for c in p if isinstance(c.tag, str)]
            if not typed:
                problems.append(f"{pwhere}: no value")
                continue
            kind = _local(typed[0].tag)[1]
            if kind not in ("Real", "Integer", "Boolean", "String"):
                problems.append(f"{pwhere}: {kind} values are not supported (Real, Integer, Boolean, String)")
                continue
            out.append((prefix + p.get("name"), kind, typed[0].get("value"), typed[0].get("unit"), pwhere))
    return out


def _convert(var, kind: str, text: str | None, unit: str | None, where: str, problems: list[str]):
    if text is None:
        problems.append(f"{where}: no value attribute")
        return None
    if unit and var.unit and unit != var.unit:
        problems.append(f"{where}: value in {unit!r}, but {var.name} is in {var.unit!r}: unit conversion of "
                        f"parameter values is not supported")
        return None
    want = var.call_type
    try:
        if kind == "Real":
            v = float(text)
            if want == "Real":
                return v
            if want == "Integer" and v.is_integer():
                return int(v)
        elif kind == "Integer":
            v = int(text)
            if want == "Real":
                return float(v)
            if want == "Integer":
                return v
        elif kind == "Boolean":
            if want == "Boolean":
                t = text.strip().lower()
                if t not in ("true", "false", "1", "0"):
                    raise ValueError(text)
                return t in ("true", "1")
        elif kind == "String" and want == "String":
            return text
    except ValueError:
        problems.append(f"{where}: {kind} value {text!r} is not valid")
        return None
    problems.append(f"{where}: a {kind} value for {var.name}, which is {var.type}")
    return None


def import_ssp(path: str | Path, *, step: float | None = None, stop: float | None = None,
               strict: bool = False) -> tuple[SspSystem, SystemStructure]:
    """Read an SSP (``.ssp`` archive, unpacked directory, or ``.ssd`` file) into (SspSystem, SystemStructure).

    ``step`` and ``stop`` override (or supply) the base step and stop time. ``strict`` is passed to
    :func:`~orchestrator.structure.build_structure` (False: FMUs whose model description FMPy's validation
    rejects are accepted with a warning, as other tools accept them). Raises :class:`SspError` listing
    every unsupported or invalid element, or :class:`~orchestrator.errors.StructureError`.
    """
    from lxml import etree

    from .errors import FmuLoadError
    from .fmi import read_fmu

    path = Path(path)
    workdir = None
    if not path.exists():
        raise SspError([f"{path}: no such file or directory"], what="import")
    if path.is_dir():
        ssd_path = path / SSD_NAME
    elif path.suffix.lower() == ".ssd":
        ssd_path = path
    else:
        if not zipfile.is_zipfile(path):
            raise SspError([f"{path}: not an SSP (a zip archive with {SSD_NAME}), an SSP directory or an .ssd file"],
                           what="import")
        workdir = tempfile.TemporaryDirectory(prefix="traverse_ssp_")
        try:
            _safe_extract(path, Path(workdir.name))
        except BaseException:
            workdir.cleanup()
            raise
        ssd_path = Path(workdir.name) / SSD_NAME
    try:
        system, structure = _import(path, ssd_path, step, stop, strict, etree, read_fmu, FmuLoadError)
    except BaseException:
        if workdir is not None:
            workdir.cleanup()
        raise
    system._workdir = workdir
    return system, structure


def _import(path, ssd_path, step, stop, strict, etree, read_fmu, FmuLoadError):
    # an archive's members are named "<archive>!<member>", files by their path
    label = str(ssd_path) if path.is_dir() or ssd_path == path else f"{path}!{SSD_NAME}"
    if not ssd_path.is_file():
        raise SspError([f"{path}: no {SSD_NAME}"], what="import")
    try:
        root = etree.parse(str(ssd_path)).getroot()
    except etree.XMLSyntaxError as exc:
        raise SspError([f"{label}: not well-formed XML ({' '.join(str(exc).split())})"], what="import") from None
    if root.tag != f"{{{NS['ssd']}}}SystemStructureDescription":
        raise SspError([f"{label}: the root element is {root.tag!r}, not ssd:SystemStructureDescription"],
                       what="import")
    version = root.get("version")
    if version != "1.0":
        raise SspError([f"{label}: SSP version {version!r}: only SSP 1.0 is supported"], what="import")
    schema = _schema_problems(root, "SystemStructureDescription.xsd", label)
    if schema:
        raise SspError(schema, what="import")
    ssd_dir = ssd_path.parent

    def show(p: Path) -> str:  # a file of an unpacked archive as "<archive>!<member>"
        if label.endswith(f"!{SSD_NAME}"):
            try:
                return f"{path}!{Path(p).resolve().relative_to(ssd_dir.resolve()).as_posix()}"
            except ValueError:
                pass
        return str(p)

    problems: list[str] = []
    warnings: list[str] = []
    system = root.find("ssd:System", NS)
    sys_where = f"{label}{_line(system)}: System {system.get('name')!r}"
    if system.find("ssd:Connectors", NS) is not None:
        problems.append(f"{sys_where}: system-level connectors are not supported (libcosim and ecos reject them "
                        f"too): connect the components' connectors directly")
    if system.find("ssd:SignalDictionaries", NS) is not None:
        problems.append(f"{sys_where}: SignalDictionaries are not supported")

    # -- experiment
    base_step = step
    start, stop_time = 0.0, stop
    output_interval, algorithm = None, "jacobi"
    exp = root.find("ssd:DefaultExperiment", NS)
    if exp is not None:
        where = f"{label}{_line(exp)}: DefaultExperiment"
        start = _float_attr(exp, "startTime", where, problems) or 0.0
        if stop_time is None:
            stop_time = _float_attr(exp, "stopTime", where, problems)
        for fsa in exp.iterfind(f"ssd:Annotations/ssc:Annotation[@type='{OSP_ANNOTATION_TYPE}']/osp:Algorithm/*", NS):
            if _local(fsa.tag)[1] != "FixedStepAlgorithm":
                problems.append(f"{label}{_line(fsa)}: OSP algorithm {_local(fsa.tag)[1]!r} is not supported "
                                f"(FixedStepAlgorithm)")
            elif base_step is None:
                base_step = _float_attr(fsa, "baseStepSize", f"{label}{_line(fsa)}: FixedStepAlgorithm", problems)
    dropped: list[str] = []
    for ex in root.iterfind(f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']/{{{TRAVERSE_NS}}}Export", NS):
        oi = _float_attr(ex, "outputInterval", f"{label}{_line(ex)}", problems)
        output_interval = oi if oi is not None else output_interval
        algorithm = ex.get("algorithm", algorithm)
        dropped += [f"t = {d.get('time')} s: {d.get('target')} = {d.get('value')}"
                    for d in ex.iterfind(f"{{{TRAVERSE_NS}}}DroppedEvent")]
    if dropped:
        warnings.append(f"the scenario this SSP was exported from had {len(dropped)} timed event(s) that SSP cannot "
                        f"carry; they are not applied: " + "; ".join(dropped))
    if base_step is None:
        problems.append(f"{label}: no base step: the SSD has no osp:FixedStepAlgorithm baseStepSize annotation in "
                        f"its DefaultExperiment; give the step (traverse run --step)")
    elif base_step <= 0:
        problems.append(f"{label}: base step {base_step!r} must be positive")
    if stop_time is None:
        problems.append(f"{label}: no stop time: the DefaultExperiment has no stopTime; give it (traverse run --stop)")
    elif base_step and stop_time <= start:
        problems.append(f"{label}: stop time {stop_time!r} s is not after the start time {start!r} s")
    from .algorithms import ALGORITHMS  # the names only: the import stays apart from the stepping

    if algorithm not in ALGORITHMS:
        problems.append(f"{label}: org.traverse algorithm {algorithm!r}: expected one of {', '.join(ALGORITHMS)}")

    # -- elements
    elements_el = system.find("ssd:Elements", NS)
    components: list[dict] = []
    by_element: dict[str, dict] = {}
    for el in (elements_el if elements_el is not None else ()):
        if not isinstance(el.tag, str):
            continue
        kind = _local(el.tag)[1]
        where = f"{label}{_line(el)}: {kind} {el.get('name')!r}"
        if kind == "System":
            problems.append(f"{where}: nested systems are not supported (flatten the system: one level of "
                            f"components)")
            continue
        if kind != "Component":
            problems.append(f"{where}: {kind} elements are not supported (only FMU components)")
            continue
        ctype = el.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            what = "a referenced SSD/SSP" if "ssp" in ctype else f"type {ctype!r}"
            problems.append(f"{where}: {what} is not supported (only {FMU_TYPE})")
            continue
        if el.get("implementation", "any") not in ("any", "CoSimulation"):
            problems.append(f"{where}: implementation={el.get('implementation')!r} is not supported (CoSimulation)")
            continue
        fmu = _resolve_uri(el.get("source"), ssd_dir, where, problems)
        if fmu is None:
            continue
        if not fmu.is_file():
            problems.append(f"{where}: FMU {el.get('source')!r} not found ({fmu})")
            continue
        try:
            info = read_fmu(fmu, strict=False)
        except FmuLoadError as exc:
            problems.append(f"{where}: {exc}")
            continue
        ename = el.get("name")
        comp = {"element": ename, "name": instance_name(ename), "fmu": fmu, "info": info, "where": where,
                "values": {}, "hint": None}
        for cn in el.iterfind("ssd:Connectors/ssd:Connector", NS):
            var = info.variables.get(cn.get("name"))
            cwhere = f"{label}{_line(cn)}: connector {ename}.{cn.get('name')}"
            if var is None:
                problems.append(f"{cwhere}: {fmu.name} has no variable {cn.get('name')!r}")
            elif cn.get("kind") != var.causality and cn.get("kind") != "unspecified":
                problems.append(f"{cwhere}: kind {cn.get('kind')!r}, but the FMU variable's causality is "
                                f"{var.causality!r}")
        for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            for name, kind_, text, unit, pwhere in _parameter_sets(b, ssd_dir, label, f"{label}{_line(b)}: {ename}",
                                                                   problems, show):
                comp["values"][name] = (kind_, text, unit, pwhere)
        for hint in el.iterfind(f"ssd:Annotations/ssc:Annotation[@type='{OSP_ANNOTATION_TYPE}']/osp:StepSizeHint", NS):
            comp["hint"] = _float_attr(hint, "value", f"{label}{_line(hint)}: StepSizeHint", problems)
        if ename in by_element:
            problems.append(f"{where}: duplicate element name")
            continue
        by_element[ename] = comp
        components.append(comp)
    # system-level bindings: hierarchical names "<element>.<variable>", taking precedence
    for b in system.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        for name, kind_, text, unit, pwhere in _parameter_sets(b, ssd_dir, label, f"{label}{_line(b)}: System",
                                                               problems, show):
            owner = max((e for e in by_element if name.startswith(e + ".")), key=len, default=None)
            if owner is None:
                warnings.append(f"{pwhere}: names no element of the system; ignored (SSP ignores unmatched names)")
                continue
            by_element[owner]["values"][name[len(owner) + 1:]] = (kind_, text, unit, pwhere)

    # -- connections
    connections: list[Connection] = []
    linear: dict[tuple, tuple[float, float, str]] = {}
    conns_el = system.find("ssd:Connections", NS)
    for cx in (conns_el.iterfind("ssd:Connection", NS) if conns_el is not None else ()):
        se, sc, ee, ec = (cx.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector"))
        where = f"{label}{_line(cx)}: Connection {se or '(system)'}.{sc} -> {ee or '(system)'}.{ec}"
        if se is None or ee is None:
            problems.append(f"{where}: connections to system-level connectors are not supported (libcosim and ecos "
                            f"reject them too)")
            continue
        missing = [e for e in (se, ee) if e not in by_element]
        if missing:
            problems.append(f"{where}: no component {missing[0]!r} in the system")
            continue
        for t in cx:
            if not isinstance(t.tag, str):
                continue
            prefix, local = _local(t.tag)
            if local in ("BooleanMappingTransformation", "IntegerMappingTransformation",
                         "EnumerationMappingTransformation"):
                problems.append(f"{where}: {local} is not supported")
            elif local == "LinearTransformation":
                factor = _float_attr(t, "factor", where, problems)
                offset = _float_attr(t, "offset", where, problems)
                linear[(by_element[ee]["name"], ec)] = (1.0 if factor is None else factor,
                                                        0.0 if offset is None else offset, where)
        if cx.get("suppressUnitConversion", "false") in ("true", "1"):
            su = by_element[se]["info"].variables.get(sc)
            tu = by_element[ee]["info"].variables.get(ec)
            if su is not None and tu is not None and su.unit != tu.unit:
                problems.append(f"{where}: suppressUnitConversion between {su.unit!r} and {tu.unit!r} is not supported")
        connections.append(Connection((by_element[se]["name"], sc), (by_element[ee]["name"], ec), location=where))

    # -- components with typed values and step multiples
    built: list[Component] = []
    for comp in components:
        info = comp["info"]
        params, starts = {}, {}
        for name, (kind_, text, unit, pwhere) in comp["values"].items():
            var = info.variables.get(name)
            if var is None:
                warnings.append(f"{pwhere}: {info.path.name} has no variable {name!r}; ignored (SSP ignores "
                                f"unmatched names)")
                continue
            value = _convert(var, kind_, text, unit, pwhere, problems)
            if value is None:
                continue
            if var.causality == "parameter":
                params[name] = value
            elif var.causality == "input":
                starts[name] = value
            else:
                problems.append(f"{pwhere}: {name} is a {var.causality}, which a parameter set cannot set")
        multiple = 1
        if comp["hint"] is not None and base_step:
            ratio = comp["hint"] / base_step
            if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-6:
                problems.append(f"{comp['where']}: osp:StepSizeHint {comp['hint']!r} s is not a whole multiple of "
                                f"the base step {base_step!r} s")
            else:
                multiple = int(round(ratio))
        built.append(Component(name=comp["name"], fmu=comp["fmu"], parameters=params, start_values=starts,
                               step_multiple=multiple, location=comp["where"]))
    # start values of connected inputs: the connection sets them, as SSP tools do
    connected = {cn.target for cn in connections}
    built = [dataclasses.replace(c, start_values={k: v for k, v in c.start_values.items()
                                                  if (c.name, k) not in connected})
             for c in built]
    if problems:
        raise SspError(problems, what="import")
    structure = build_structure(built, connections, strict=strict)
    for target, (factor, offset, where) in linear.items():
        gain, off = structure.conversions[target]
        if not (math.isclose(factor, gain, rel_tol=1e-12, abs_tol=1e-15)
                and math.isclose(offset, off, rel_tol=1e-12, abs_tol=1e-12)):
            problems.append(f"{where}: LinearTransformation factor={factor!r} offset={offset!r} is not supported: "
                            f"connections here convert units only, and the FMUs' units give factor={gain!r} "
                            f"offset={off!r}")
    if problems:
        raise SspError(problems, what="import")
    for w in warnings:
        _LOG.warning("%s", w)
    if output_interval is None:
        output_interval = max(base_step, 0.02)
    return SspSystem(path=path, name=root.get("name", path.stem), start=start, stop=stop_time, step=base_step,
                     output_interval=output_interval, algorithm=algorithm,
                     elements={c["name"]: c["element"] for c in components}, warnings=tuple(warnings),
                     dropped_events=tuple(dropped)), structure
