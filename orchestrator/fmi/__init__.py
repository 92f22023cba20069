"""The FMI layer: FMUs through FMPy, and the only package of the orchestrator that touches ctypes.

* :mod:`.description`: what a modelDescription.xml declares (:func:`read_fmu` -> :class:`FmuInfo`);
* :mod:`.extraction`: FMU files unpacked once per simulation (:class:`Extractions`);
* :mod:`.instance`: checked instances (:class:`Instance`) and the precompiled calls a master's loop makes
  (:class:`ValueBatch`, :class:`StepCall`, :class:`StateStore`): the slave seam the algorithms see.
"""

from .description import (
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

__all__ = [
    "BASE_UNITS",
    "CALL_TYPES",
    "Extractions",
    "FmuInfo",
    "FmuState",
    "Instance",
    "StateStore",
    "StepCall",
    "UnitDefinition",
    "ValueBatch",
    "Variable",
    "current_platform",
    "decode_value",
    "encode_value",
    "read_fmu",
]
