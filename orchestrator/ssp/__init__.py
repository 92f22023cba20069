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

from .export import SspExport, export_scenario, export_ssp
from .importer import SspSystem, import_ssp
from .names import NS, PARAMETER_SET, SSD_NAME, SspError, instance_name, ssp_name
from .schema import validate_ssp

__all__ = [
    "NS",
    "PARAMETER_SET",
    "SSD_NAME",
    "SspError",
    "SspExport",
    "SspSystem",
    "export_scenario",
    "export_ssp",
    "import_ssp",
    "instance_name",
    "ssp_name",
    "validate_ssp",
]
