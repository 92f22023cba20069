"""FMU files unpacked once per simulation, shared by their instances.

FMUs made with pythonfmu run inside this Python process and every instantiation puts the FMU's resources
folder on ``sys.path``; :class:`Extractions` removes the folders and those entries when closed, and
:func:`drop_fmu_resource_paths` those that other code's instantiations left (this module is the one place
that edits ``sys.path``).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path
from xml.etree import ElementTree

import fmpy

from ..errors import FmuLoadError
from .description import FmuInfo, current_platform, one_line

# extraction


class Extractions:
    """Each FMU file unpacked once into its own temporary folder, shared by all its instances.

    Only what an instance can load is unpacked: never the binaries for other platforms, and this
    platform's only where asked (``binaries``, or :meth:`for_instance`): a pythonfmu FMU called directly
    runs its slave class in this interpreter, and its binary is two thirds of the archive (convoy_8's six
    FMUs unpack in 13 ms each instead of 21).
    """

    def __init__(self):
        self._dirs: dict[Path, Path] = {}
        self._with_binaries: set[Path] = set()

    def directory(self, info: FmuInfo, *, binaries: bool = True) -> Path:
        """The folder ``info``'s file is unpacked in, with this platform's binaries unless ``binaries`` is
        false (asked for later, they are added to the same folder)."""
        key = info.path.resolve()
        own = f"binaries/{current_platform(info.fmi_version)}/"
        if key not in self._dirs:
            target = Path(tempfile.mkdtemp(prefix=f"traverse_{info.model_identifier}_"))
            try:
                fmpy.extract(
                    str(info.path),
                    str(target),
                    include=lambda n: not n.startswith("binaries/") or (binaries and n.startswith(own)),
                )
                root = ElementTree.parse(target / "modelDescription.xml").getroot()
                guid = root.get("guid") or root.get("instantiationToken")  # FMI 2.0 or 3.0
            except Exception as exc:  # noqa: BLE001 - zip and XML errors alike end the extraction
                shutil.rmtree(target, ignore_errors=True)
                raise FmuLoadError(info.path, f"cannot be extracted: {one_line(exc)}") from None
            if guid != info.guid:
                shutil.rmtree(target, ignore_errors=True)
                raise FmuLoadError(info.path, f"changed since it was read (guid {info.guid} is now {guid})")
            self._dirs[key] = target
            if binaries:
                self._with_binaries.add(key)
        elif binaries and key not in self._with_binaries:
            try:
                fmpy.extract(str(info.path), str(self._dirs[key]), include=lambda n: n.startswith(own))
            except Exception as exc:  # noqa: BLE001 - as above; the folder stays for the instances using it
                raise FmuLoadError(info.path, f"cannot be extracted: {one_line(exc)}") from None
            self._with_binaries.add(key)
        return self._dirs[key]

    def for_instance(self, info: FmuInfo) -> Path:
        """The folder :func:`~orchestrator.fmi.make_instance` needs for ``info``: without binaries where it
        will call the FMU directly (made by pythonfmu, with the slave module its binary would load), with
        this platform's otherwise."""
        from .direct import called_directly, is_pythonfmu

        if called_directly(info):
            target = self.directory(info, binaries=False)
            if is_pythonfmu(info, target):
                return target
        return self.directory(info)

    def close(self) -> None:
        """Remove the folders. Call only after every instance made from them has been freed."""
        for target in self._dirs.values():
            prefix = str(target)
            # pythonfmu put each FMU's resources folder on sys.path; the folders are about to disappear
            sys.path[:] = [p for p in sys.path if p != prefix and not p.startswith(prefix + os.sep)]
            shutil.rmtree(target, ignore_errors=True)
        self._dirs.clear()
        self._with_binaries.clear()


def drop_fmu_resource_paths() -> int:
    """Remove from ``sys.path`` the FMU resource folders that pythonfmu instantiations left there.

    Each holds a copy of ``components``: a worker process spawned by a local cluster inherits the
    client's ``sys.path``, and after the client has run an FMU in-process (a notebook that called
    run_scenario, the tests) such a worker would import that copy (or a deleted one) instead of the
    project. Returns how many entries were removed.
    """
    keep = []
    for entry in sys.path:
        p = Path(entry) if entry else None
        if p is not None and p.name == "resources" and (not p.exists() or (p.parent / "modelDescription.xml").exists()):
            continue
        keep.append(entry)
    removed = len(sys.path) - len(keep)
    sys.path[:] = keep
    return removed
