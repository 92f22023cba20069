"""Export: a system structure (or a scenario) as an SSP 1.0 archive other tools run."""

from __future__ import annotations

import math
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from components.problems import Problems

from ..fmi import BASE_UNITS
from ..structure import Component, SystemStructure
from .names import (
    _LOG,
    _NS_PER_S,
    ANNOTATION_TYPE,
    FMU_TYPE,
    NS,
    OSP_ANNOTATION_TYPE,
    PARAMETER_SET,
    SSD_NAME,
    TRAVERSE_NS,
    SspError,
    ssp_name,
)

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
    kind = var.kind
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
    if kind == "Binary":  # an FMI 3.0 Binary: its bytes as hexadecimal digits (what the importer reads back)
        return "String", value.hex() if isinstance(value, (bytes, bytearray)) else str(value)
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

    root = etree.Element(f"{{{NS['ssv']}}}ParameterSet", nsmap={"ssv": NS["ssv"]}, version="1.0", name=PARAMETER_SET)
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
            if var.kind != "Real" or not var.unit or var.unit in dropped:
                continue
            d = info.units.get(var.unit)
            if d is None or d.exponents is None:
                dropped.add(var.unit)
                table.pop(var.unit, None)
                continue
            known = table.get(var.unit)
            if known is not None and (known.exponents, known.factor, known.offset) != (d.exponents, d.factor, d.offset):
                warnings.append(
                    f"unit {var.unit!r} is defined differently by two FMUs ({info.path.name} is one): "
                    f"the SSD gives its connectors no unit"
                )
                dropped.add(var.unit)
                table.pop(var.unit, None)
                continue
            table[var.unit] = d
    return table


def export_ssp(
    structure: SystemStructure,
    out: str | Path,
    *,
    start: float = 0.0,
    stop: float | None = None,
    step: float | None = None,
    name: str = "system",
    description: str = "",
    output_interval: float | None = None,
    algorithm: str | None = None,
    source: str = "",
) -> SspExport:
    """Write ``structure`` as the SSP 1.0 archive ``out``; returns an :class:`SspExport`.

    ``start``/``stop`` go into the DefaultExperiment, ``step`` (the base step) into its OSP annotation;
    ``output_interval``, ``algorithm`` and ``source`` (the scenario) into the ``org.traverse`` annotation.
    Events of the structure cannot travel: they are listed there and warned about.
    """
    from lxml import etree

    if not isinstance(structure, SystemStructure):
        raise SspError(
            [f"export_ssp: expected a SystemStructure (see build_structure), got {type(structure).__name__}"],
            what="export",
        )
    out = Path(out)
    problems = Problems()
    warnings: list[str] = []
    elements: dict[str, str] = {}
    for c in structure.components:
        try:
            elements[c.name] = ssp_name(c.name)
        except SspError as exc:
            problems += exc.problems
    clashes: dict[str, list[str]] = {}
    for inst, el in elements.items():
        clashes.setdefault(el.lower(), []).append(inst)
    for group in clashes.values():
        if len(group) > 1:  # archive member names of the .ssv files must not collide on any file system
            problems.append(f"instances {', '.join(map(repr, group))} differ only in letter case: rename one")
    if step is not None and stop is not None:
        # an archive whose experiment cannot be stepped to its end is refused here, not by the importer
        span, h = round((stop - start) * _NS_PER_S), round(step * _NS_PER_S)
        if h <= 0 or span <= 0 or span % h:
            problems.append(
                f"stop time {stop!r} s is not start {start!r} s plus a positive whole number of base "
                f"steps of {step!r} s (--stop, or the scenario's simulation.stop and simulation.step)"
            )
    if problems:
        raise SspError(problems, what="export")

    def q(prefix: str, tag: str) -> str:
        return f"{{{NS[prefix]}}}{tag}"

    root = etree.Element(
        q("ssd", "SystemStructureDescription"),
        nsmap={k: NS[k] for k in ("ssd", "ssc", "ssv", "osp")},
        version="1.0",
        name=name,
        generationTool="traverse (orchestrator.ssp)",
    )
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
        comp = etree.SubElement(
            xml_elements,
            q("ssd", "Component"),
            name=el,
            type=FMU_TYPE,
            source=fmu_member[key],
            implementation=info.interface,
        )
        conns = etree.SubElement(comp, q("ssd", "Connectors"))
        for var in (*info.inputs, *info.outputs):
            cn = etree.SubElement(conns, q("ssd", "Connector"), name=var.name, kind=var.causality)
            kind = var.kind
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
        solver = info.interface == "ModelExchange" and (c.tolerance is not None or c.max_step is not None)
        if solver or c.switch_indicators:
            # what the master needs of this component beyond SSP (a Model Exchange FMU's solver settings, the
            # outputs marking its discrete switches): an annotation other tools ignore
            ann = etree.SubElement(
                etree.SubElement(comp, q("ssd", "Annotations")), q("ssc", "Annotation"), type=ANNOTATION_TYPE
            )
            if solver:
                settings = {"tolerance": c.tolerance, "maxStep": c.max_step}
                etree.SubElement(
                    ann,
                    f"{{{TRAVERSE_NS}}}Integrator",
                    {k: _num(v) for k, v in settings.items() if v is not None},
                    nsmap={"traverse": TRAVERSE_NS},
                )
            for name in c.switch_indicators:
                etree.SubElement(ann, f"{{{TRAVERSE_NS}}}SwitchIndicator", name=name, nsmap={"traverse": TRAVERSE_NS})
        if c.step_multiple != 1:
            if step_ns is None:
                problems.append(f"instance {c.name!r}: step multiple {c.step_multiple} needs the base step (step=)")
            else:
                ann = etree.SubElement(
                    etree.SubElement(comp, q("ssd", "Annotations")), q("ssc", "Annotation"), type=OSP_ANNOTATION_TYPE
                )
                etree.SubElement(ann, q("osp", "StepSizeHint"), value=_num(c.step_multiple * step_ns / _NS_PER_S))
                warnings.append(
                    f"instance {c.name!r} steps every {c.step_multiple} base steps: written as "
                    f"osp:StepSizeHint, which libcosim reads and ecos ignores "
                    f"(ecos steps it every base step)"
                )
    if structure.connections:
        xml_conns = etree.SubElement(system, q("ssd", "Connections"))
        for target, cn in structure.connections.items():
            (sc, sv), (tc, tv) = cn.source, target
            x = etree.SubElement(
                xml_conns,
                q("ssd", "Connection"),
                startElement=elements[sc],
                startConnector=sv,
                endElement=elements[tc],
                endConnector=tv,
            )
            gain, offset = structure.conversions[target]
            if (gain, offset) != (1.0, 0.0):
                # the tools do not convert units themselves; both attributes, as ecos reads a missing one as 0
                etree.SubElement(x, q("ssc", "LinearTransformation"), factor=_num(gain), offset=_num(offset))
    if units:
        xml_units = etree.SubElement(root, q("ssd", "Units"))
        for uname in sorted(units):
            d = units[uname]
            u = etree.SubElement(xml_units, q("ssc", "Unit"), name=uname)
            attrs = {b: str(e) for b, e in zip(BASE_UNITS, d.exponents) if e}
            if d.factor != 1.0:
                attrs["factor"] = _num(d.factor)
            if d.offset != 0.0:
                attrs["offset"] = _num(d.offset)
            etree.SubElement(u, q("ssc", "BaseUnit"), **attrs)
    exp = etree.SubElement(root, q("ssd", "DefaultExperiment"), startTime=_num(start))
    if stop is not None:
        exp.set("stopTime", _num(stop))
    if step is not None:
        ann = etree.SubElement(
            etree.SubElement(exp, q("ssd", "Annotations")), q("ssc", "Annotation"), type=OSP_ANNOTATION_TYPE
        )
        alg = etree.SubElement(ann, q("osp", "Algorithm"))
        fsa = etree.SubElement(alg, q("osp", "FixedStepAlgorithm"), baseStepSize=_num(step))
        if all("pythonfmu" in structure.fmus[c.name].generation_tool.lower() for c in structure.components):
            # pythonfmu FMUs all run in the one Python interpreter of the host: libcosim's worker threads would
            # only contend for its lock (one thread measured 25 % faster on the paper's scenario)
            fsa.set("numWorkerThreads", "1")
    ann = etree.SubElement(
        etree.SubElement(root, q("ssd", "Annotations")), q("ssc", "Annotation"), type=ANNOTATION_TYPE
    )
    info_el = etree.SubElement(
        ann,
        f"{{{TRAVERSE_NS}}}Export",
        nsmap={"traverse": TRAVERSE_NS},
        nameMapping="instance names with '.' are element names with '__'",
    )
    if source:
        info_el.set("scenario", source)
    if output_interval is not None:
        info_el.set("outputInterval", _num(output_interval))
    if algorithm:
        info_el.set("algorithm", algorithm)
    for ev in structure.events:
        etree.SubElement(
            info_el,
            f"{{{TRAVERSE_NS}}}DroppedEvent",
            time=_num(ev.time),
            target=".".join(ev.target),
            value=str(ev.value),
        )
    if structure.events:
        warnings.append(
            f"{len(structure.events)} timed event(s) cannot travel in SSP: they are listed in the "
            f"org.traverse annotation and another tool runs without them"
        )
    if problems:
        raise SspError(problems, what="export")
    members = {SSD_NAME: etree.tostring(root, xml_declaration=True, encoding="UTF-8", pretty_print=True), **members}
    if out.is_dir():
        raise SspError([f"{out}: a directory; expected the path of the archive to write (.ssp)"], what="export")
    tmp = out.with_name(out.name + ".part")  # the archive appears whole or not at all
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for member, content in members.items():
                zi = zipfile.ZipInfo(member, date_time=(1980, 1, 1, 0, 0, 0))
                zi.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(zi, content if isinstance(content, bytes) else Path(content).read_bytes())
        tmp.replace(out)
    except OSError as exc:  # the user's path named, not the temporary one beside it
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        raise SspError([f"{out}: cannot be written ({exc.strerror or exc})"], what="export") from None
    for w in warnings:
        _LOG.warning("%s: %s", out, w)
    return SspExport(path=out, elements=dict(elements), warnings=tuple(warnings))


def export_scenario(
    scenario_path: str | Path,
    out: str | Path,
    *,
    overrides: Mapping[str, Any] | None = None,
    stop: float | None = None,
    step: float | None = None,
    fmu_dir=None,
    build_stale: bool = True,
) -> SspExport:
    """A scenario file (expanded as ``traverse run`` expands it) as an SSP archive."""
    from ..api import prepare_system

    scenario, structure = prepare_system(
        scenario_path, step=step, overrides=overrides, fmu_dir=fmu_dir, build_stale=build_stale
    )
    return export_ssp(
        structure,
        out,
        start=scenario.start,
        stop=stop if stop is not None else scenario.stop,
        step=scenario.step,
        name=Path(scenario.path).stem,
        description=f"exported from {Path(scenario.path).name} by traverse",
        output_interval=scenario.output_interval,
        algorithm=scenario.algorithm,
        source=Path(scenario.path).name,
    )
