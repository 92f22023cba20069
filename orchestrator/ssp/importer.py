"""Import: an SSP (ours or another tool's) into a validated structure and its experiment."""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import weakref
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any
from urllib.parse import unquote, urlparse

from components.problems import Problems

from ..structure import Component, Connection, SystemStructure, build_structure
from .names import (
    _LOG,
    _SSV_TYPE,
    ANNOTATION_TYPE,
    FMU_TYPE,
    NS,
    OSP_ANNOTATION_TYPE,
    SSD_NAME,
    TRAVERSE_NS,
    SspError,
    instance_name,
)
from .schema import _schema_problems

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


class _Extraction:
    """Where an SSP archive is unpacked: removed by ``SspSystem.close``, else once the system is collected
    or at exit. The system's FMUs are read from it for as long as the system lives, so a system nobody
    closes (an experiment loaded through the API) is the expected case, not a leak to warn about, as
    ``tempfile.TemporaryDirectory`` does."""

    def __init__(self) -> None:
        self.name = tempfile.mkdtemp(prefix="traverse_ssp_")
        self._remove = weakref.finalize(self, shutil.rmtree, self.name, ignore_errors=True)

    def cleanup(self) -> None:
        self._remove()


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
    problems.append(f"{where}: source {uri!r}: only relative paths and file: URIs are supported (not {parsed.scheme}:)")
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
            problems.append(
                f"{where}: ParameterBinding {attr}={value!r} is not supported (supported: {', '.join(supported)})"
            )
            return []
    if binding.find("ssd:ParameterMapping", NS) is not None:
        problems.append(
            f"{where}: ParameterBinding with a ParameterMapping is not supported (apply the mapping "
            f"to the parameter names first)"
        )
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
        problems.append(
            f"{where}: value in {unit!r}, but {var.name} is in {var.unit!r}: unit conversion of "
            f"parameter values is not supported"
        )
        return None
    want = var.kind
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
        elif kind == "String" and want == "Binary":  # FMI 3.0 Binary: hexadecimal digits
            return bytes.fromhex(text)
    except ValueError:
        problems.append(f"{where}: {kind} value {text!r} is not valid")
        return None
    problems.append(f"{where}: a {kind} value for {var.name}, which is {var.type}")
    return None


def import_ssp(
    path: str | Path, *, step: float | None = None, stop: float | None = None, strict: bool = False
) -> tuple[SspSystem, SystemStructure]:
    """Read an SSP (``.ssp`` archive, unpacked directory, or ``.ssd`` file) into (SspSystem, SystemStructure).

    ``step`` and ``stop`` override (or supply) the base step and stop time. ``strict`` is passed to
    :func:`~orchestrator.structure.build_structure` (False: FMUs whose model description FMPy's validation
    rejects are accepted with a warning, as other tools accept them). Raises :class:`SspError` listing
    every unsupported or invalid element, or :class:`~orchestrator.errors.StructureError`.
    """
    from lxml import etree

    from ..errors import FmuLoadError
    from ..fmi import read_fmu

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
            raise SspError(
                [f"{path}: not an SSP (a zip archive with {SSD_NAME}), an SSP directory or an .ssd file"], what="import"
            )
        workdir = _Extraction()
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
        raise SspError(
            [f"{label}: the root element is {root.tag!r}, not ssd:SystemStructureDescription"], what="import"
        )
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

    problems = Problems()
    warnings: list[str] = []
    system = root.find("ssd:System", NS)
    sys_where = f"{label}{_line(system)}: System {system.get('name')!r}"
    if system.find("ssd:Connectors", NS) is not None:
        problems.append(
            f"{sys_where}: system-level connectors are not supported (libcosim and ecos reject them "
            f"too): connect the components' connectors directly"
        )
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
                problems.append(
                    f"{label}{_line(fsa)}: OSP algorithm {_local(fsa.tag)[1]!r} is not supported (FixedStepAlgorithm)"
                )
            elif base_step is None:
                base_step = _float_attr(fsa, "baseStepSize", f"{label}{_line(fsa)}: FixedStepAlgorithm", problems)
    dropped: list[str] = []
    for ex in root.iterfind(f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']/{{{TRAVERSE_NS}}}Export", NS):
        oi = _float_attr(ex, "outputInterval", f"{label}{_line(ex)}", problems)
        output_interval = oi if oi is not None else output_interval
        algorithm = ex.get("algorithm", algorithm)
        dropped += [
            f"t = {d.get('time')} s: {d.get('target')} = {d.get('value')}"
            for d in ex.iterfind(f"{{{TRAVERSE_NS}}}DroppedEvent")
        ]
    if dropped:
        warnings.append(
            f"the scenario this SSP was exported from had {len(dropped)} timed event(s) that SSP cannot "
            f"carry; they are not applied: " + "; ".join(dropped)
        )
    if base_step is None:
        problems.append(
            f"{label}: no base step: the SSD has no osp:FixedStepAlgorithm baseStepSize annotation in "
            f"its DefaultExperiment; give the step (traverse run --step)"
        )
    elif base_step <= 0:
        problems.append(f"{label}: base step {base_step!r} must be positive")
    if stop_time is None:
        problems.append(f"{label}: no stop time: the DefaultExperiment has no stopTime; give it (traverse run --stop)")
    elif base_step and stop_time <= start:
        problems.append(f"{label}: stop time {stop_time!r} s is not after the start time {start!r} s")
    from ..algorithms import ALGORITHMS  # the names only: the import stays apart from the stepping

    if algorithm not in ALGORITHMS:
        problems.append(f"{label}: org.traverse algorithm {algorithm!r}: expected one of {', '.join(ALGORITHMS)}")

    # -- elements
    elements_el = system.find("ssd:Elements", NS)
    components: list[dict] = []
    by_element: dict[str, dict] = {}
    for el in elements_el if elements_el is not None else ():
        if not isinstance(el.tag, str):
            continue
        kind = _local(el.tag)[1]
        where = f"{label}{_line(el)}: {kind} {el.get('name')!r}"
        if kind == "System":
            problems.append(f"{where}: nested systems are not supported (flatten the system: one level of components)")
            continue
        if kind != "Component":
            problems.append(f"{where}: {kind} elements are not supported (only FMU components)")
            continue
        ctype = el.get("type", FMU_TYPE)
        if ctype != FMU_TYPE:
            what = "a referenced SSD/SSP" if "ssp" in ctype else f"type {ctype!r}"
            problems.append(f"{where}: {what} is not supported (only {FMU_TYPE})")
            continue
        implementation = el.get("implementation", "any")
        if implementation not in ("any", "CoSimulation", "ModelExchange"):
            problems.append(
                f"{where}: implementation={implementation!r} is not supported (CoSimulation, ModelExchange)"
            )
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
        comp = {
            "element": ename,
            "name": instance_name(ename),
            "fmu": fmu,
            "info": info,
            "where": where,
            "values": {},
            "hint": None,
            "implementation": None if implementation == "any" else implementation,
        }
        for cn in el.iterfind("ssd:Connectors/ssd:Connector", NS):
            var = info.variables.get(cn.get("name"))
            cwhere = f"{label}{_line(cn)}: connector {ename}.{cn.get('name')}"
            if var is None:
                problems.append(f"{cwhere}: {fmu.name} has no variable {cn.get('name')!r}")
            elif cn.get("kind") != var.causality and cn.get("kind") != "unspecified":
                problems.append(
                    f"{cwhere}: kind {cn.get('kind')!r}, but the FMU variable's causality is {var.causality!r}"
                )
        for b in el.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            for name, kind_, text, unit, pwhere in _parameter_sets(
                b, ssd_dir, label, f"{label}{_line(b)}: {ename}", problems, show
            ):
                comp["values"][name] = (kind_, text, unit, pwhere)
        for hint in el.iterfind(f"ssd:Annotations/ssc:Annotation[@type='{OSP_ANNOTATION_TYPE}']/osp:StepSizeHint", NS):
            comp["hint"] = _float_attr(hint, "value", f"{label}{_line(hint)}: StepSizeHint", problems)
        # a Model Exchange component's solver settings (written by export-ssp; other tools ignore them)
        for integ in el.iterfind(
            f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']/{{{TRAVERSE_NS}}}Integrator", NS
        ):
            for attr, key in (("tolerance", "tolerance"), ("maxStep", "max_step")):
                if integ.get(attr) is not None:
                    comp[key] = _float_attr(integ, attr, f"{label}{_line(integ)}: Integrator {attr}", problems)
        # outputs marking the component's discrete switches (algorithms/refine.py)
        indicators = comp.setdefault("switch_indicators", [])
        for ind in el.iterfind(
            f"ssd:Annotations/ssc:Annotation[@type='{ANNOTATION_TYPE}']/{{{TRAVERSE_NS}}}SwitchIndicator", NS
        ):
            if not ind.get("name"):
                problems.append(f"{label}{_line(ind)}: SwitchIndicator without a name (the output it names)")
            else:
                indicators.append(ind.get("name"))
        if ename in by_element:
            problems.append(f"{where}: duplicate element name")
            continue
        by_element[ename] = comp
        components.append(comp)
    # system-level bindings: hierarchical names "<element>.<variable>", taking precedence
    for b in system.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", NS):
        for name, kind_, text, unit, pwhere in _parameter_sets(
            b, ssd_dir, label, f"{label}{_line(b)}: System", problems, show
        ):
            owner = max((e for e in by_element if name.startswith(e + ".")), key=len, default=None)
            if owner is None:
                warnings.append(f"{pwhere}: names no element of the system; ignored (SSP ignores unmatched names)")
                continue
            by_element[owner]["values"][name[len(owner) + 1 :]] = (kind_, text, unit, pwhere)

    # -- connections
    connections: list[Connection] = []
    linear: dict[tuple, tuple[float, float, str]] = {}
    conns_el = system.find("ssd:Connections", NS)
    for cx in conns_el.iterfind("ssd:Connection", NS) if conns_el is not None else ():
        se, sc, ee, ec = (cx.get(k) for k in ("startElement", "startConnector", "endElement", "endConnector"))
        where = f"{label}{_line(cx)}: Connection {se or '(system)'}.{sc} -> {ee or '(system)'}.{ec}"
        if se is None or ee is None:
            problems.append(
                f"{where}: connections to system-level connectors are not supported (libcosim and ecos reject them too)"
            )
            continue
        missing = [e for e in (se, ee) if e not in by_element]
        if missing:
            problems.append(f"{where}: no component {missing[0]!r} in the system")
            continue
        for t in cx:
            if not isinstance(t.tag, str):
                continue
            prefix, local = _local(t.tag)
            if local in (
                "BooleanMappingTransformation",
                "IntegerMappingTransformation",
                "EnumerationMappingTransformation",
            ):
                problems.append(f"{where}: {local} is not supported")
            elif local == "LinearTransformation":
                factor = _float_attr(t, "factor", where, problems)
                offset = _float_attr(t, "offset", where, problems)
                linear[(by_element[ee]["name"], ec)] = (
                    1.0 if factor is None else factor,
                    0.0 if offset is None else offset,
                    where,
                )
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
                warnings.append(
                    f"{pwhere}: {info.path.name} has no variable {name!r}; ignored (SSP ignores unmatched names)"
                )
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
                problems.append(
                    f"{comp['where']}: osp:StepSizeHint {comp['hint']!r} s is not a whole multiple of "
                    f"the base step {base_step!r} s"
                )
            else:
                multiple = int(round(ratio))
        built.append(
            Component(
                name=comp["name"],
                fmu=comp["fmu"],
                parameters=params,
                start_values=starts,
                step_multiple=multiple,
                location=comp["where"],
                implementation=comp["implementation"],
                tolerance=comp.get("tolerance"),
                max_step=comp.get("max_step"),
                switch_indicators=tuple(comp.get("switch_indicators", ())),
            )
        )
    # start values of connected inputs: the connection sets them, as SSP tools do
    connected = {cn.target for cn in connections}
    built = [
        dataclasses.replace(c, start_values={k: v for k, v in c.start_values.items() if (c.name, k) not in connected})
        for c in built
    ]
    if problems:
        raise SspError(problems, what="import")
    structure = build_structure(built, connections, strict=strict)
    for target, (factor, offset, where) in linear.items():
        gain, off = structure.conversions[target]
        if not (
            math.isclose(factor, gain, rel_tol=1e-12, abs_tol=1e-15)
            and math.isclose(offset, off, rel_tol=1e-12, abs_tol=1e-12)
        ):
            problems.append(
                f"{where}: LinearTransformation factor={factor!r} offset={offset!r} is not supported: "
                f"connections here convert units only, and the FMUs' units give factor={gain!r} "
                f"offset={off!r}"
            )
    if problems:
        raise SspError(problems, what="import")
    for w in warnings:
        _LOG.warning("%s", w)
    if output_interval is None:
        output_interval = max(base_step, 0.02)
    return SspSystem(
        path=path,
        name=root.get("name", path.stem),
        start=start,
        stop=stop_time,
        step=base_step,
        output_interval=output_interval,
        algorithm=algorithm,
        elements={c["name"]: c["element"] for c in components},
        warnings=tuple(warnings),
        dropped_events=tuple(dropped),
    ), structure
