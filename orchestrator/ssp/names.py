"""Element names and the constants of our SSP documents (namespaces, annotation types, file names)."""

from __future__ import annotations

import logging
import re

from ..errors import OrchestratorError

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
_PART = r"[A-Za-z0-9]+(?:_[A-Za-z0-9]+)*"
_NAME_RE = re.compile(rf"[A-Za-z][A-Za-z0-9]*(?:_[A-Za-z0-9]+)*(?:\.{_PART})*")
_NS_PER_S = 1_000_000_000


class SspError(OrchestratorError, ValueError):
    """An SSP cannot be written or read; ``problems`` lists every problem with its file (and line)."""

    def __init__(self, problems: list[str], what: str = "SSP"):
        problems = list(problems)
        super().__init__(f"{len(problems)} problem(s) with the {what}:\n  " + "\n  ".join(problems), problems=problems)


# ------------------------------------------------------------------------------------------------------
# names


def ssp_name(name: str) -> str:
    """Our instance name -> its SSP element name (``leader.engine`` -> ``leader__engine``)."""
    if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
        raise SspError(
            [
                f"instance name {name!r} has no SSP element name: libcosim accepts only C identifiers, "
                f"and the mapping '.' -> '__' needs dot-separated parts of ASCII letters, digits and "
                f"single underscores, neither starting nor ending with '_', the first starting with a "
                f"letter (rename the vehicle or component)"
            ],
            what="export",
        )
    return name.replace(".", "__")


def instance_name(element: str) -> str:
    """An SSP element name -> our instance name: the inverse of :func:`ssp_name` where it applies."""
    decoded = element.replace("__", ".")
    return decoded if _NAME_RE.fullmatch(decoded) and ssp_name(decoded) == element else element
