"""The FMI layer: FMUs through FMPy, and the only package of the orchestrator that touches ctypes.

* :mod:`.description`: what a modelDescription.xml declares (:func:`read_fmu` -> :class:`FmuInfo`);
* :mod:`.extraction`: FMU files unpacked once per simulation (:class:`Extractions`);
* :mod:`.instance`: checked instances (:class:`Instance`) and the precompiled calls a master's loop makes
  (:class:`ValueBatch`, :class:`StepCall`, :class:`StateStore`): the slave seam the algorithms see;
* :mod:`.instance3`: the same seam over FMI 3.0 co-simulation FMUs (:class:`Instance3`);
  :func:`make_instance` gives the right one for an FMU;
* :mod:`.direct`: FMUs made with pythonfmu, their slave class called in this interpreter past the C++
  bridge (:class:`~.direct.DirectInstance`), the same seam.
"""

from .description import (
    ALL_CALL_TYPES,
    BASE_UNITS,
    CALL_TYPES,
    FmuInfo,
    UnitDefinition,
    Variable,
    current_platform,
    read_fmu,
)
from .extraction import Extractions
from .instance import FmuState, Instance, StateStore, StepCall, ValueBatch, decode_value, encode_value
from .instance3 import Instance3, make_instance

__all__ = [
    "ALL_CALL_TYPES",
    "BASE_UNITS",
    "CALL_TYPES",
    "Extractions",
    "FmuInfo",
    "FmuState",
    "Instance",
    "Instance3",
    "StateStore",
    "StepCall",
    "UnitDefinition",
    "ValueBatch",
    "Variable",
    "current_platform",
    "decode_value",
    "encode_value",
    "make_instance",
    "read_fmu",
]
