"""The SSP 1.0 schemas FMPy ships: validation of an archive's documents."""

from __future__ import annotations

import zipfile
from pathlib import Path, PurePosixPath

from components.problems import Problems

from .names import SSD_NAME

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

    schemas = {
        ".ssd": "SystemStructureDescription.xsd",
        ".ssv": "SystemStructureParameterValues.xsd",
        ".ssm": "SystemStructureParameterMapping.xsd",
        ".ssb": "SystemStructureSignalDictionary.xsd",
    }
    path = Path(path)
    problems = Problems()
    if path.is_dir():
        items = [
            (str(p.relative_to(path)), p.read_bytes())
            for p in sorted(path.rglob("*"))
            if p.suffix in schemas and p.is_file()
        ]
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
