"""Build the project's FMUs into ``fmus/`` reproducibly, and tell when a built FMU is stale.

Each FMU is a pythonfmu co-simulation FMU: pythonfmu's prebuilt binaries, a copy of the pythonfmu package,
a one-class model script with a unique, versioned file name (pythonfmu imports the script by its file
stem into the host's ``sys.modules``; two FMUs sharing a script name would collide), and the part of the
``components`` package its model imports (:mod:`.closure`: the import closure of the model's module and
the skin, plus the parameter file).

Reproducible: the archive holds no clock (no generation date, fixed zip timestamps, sorted entries) and
the GUID is derived from a hash of every source that goes into the FMU, which is also stored in
``resources/traverse_build.json``: an FMU is stale when that hash differs from the sources' hash now. A
module outside an FMU's closure (the monolithic reference, the derivation, the build itself) does not
count: editing it leaves the FMU current.
"""

from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.dom.minidom import parseString
from xml.etree.ElementTree import tostring

import pythonfmu

from .. import alternatives, models, rigid_follower
from ..model_base import ComponentModel
from ..models import VERSION
from .closure import Scan, payload

COMPONENTS_DIR = Path(__file__).resolve().parents[1]
PROJECT_DIR = COMPONENTS_DIR.parent
DEFAULT_FMU_DIR = PROJECT_DIR / "fmus"
BUILD_INFO = "resources/traverse_build.json"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_OPTIONS = {
    "canHandleVariableCommunicationStepSize": True,
    "canGetAndSetFMUstate": True,
    "canSerializeFMUstate": True,
}


@dataclass(frozen=True)
class FmuSpec:
    """One FMU the project builds: its model class and the slot it fills."""

    key: str  # file stem of the FMU in fmus/ and name used in scenarios
    model_class: type[ComponentModel]
    slot: str

    @property
    def class_name(self) -> str:
        return self.model_class.model_name

    @property
    def script_name(self) -> str:
        return f"traverse_{self.key}_{VERSION.replace('.', '_')}"

    def path(self, fmu_dir: Path = DEFAULT_FMU_DIR) -> Path:
        return Path(fmu_dir) / f"{self.key}.fmu"


FMUS: tuple[FmuSpec, ...] = (
    FmuSpec("engine", models.EngineModel, "engine"),
    FmuSpec("clutch_transmission", models.ClutchTransmissionModel, "clutch_transmission"),
    FmuSpec("steering", models.SteeringModel, "steering"),
    FmuSpec("body", models.BodyModel, "body"),
    FmuSpec("leader_driver", models.LeaderDriverModel, "controller"),
    FmuSpec("follower", models.FollowerModel, "controller"),
)

# Alternative models, one per slot beside the paper's (components/alternatives.py). Kept out of FMUS, the
# paper's six (tests and docs/fmu-interfaces.md iterate over those), but built, and checked for staleness,
# with them: ALL_FMUS is what `traverse build` and the scenario runs use.
ALTERNATIVE_FMUS: tuple[FmuSpec, ...] = (
    FmuSpec("engine_table", alternatives.TableEngineModel, "engine"),
    FmuSpec("clutch_tanh", alternatives.TanhClutchTransmissionModel, "clutch_transmission"),
    FmuSpec("follower_rigid", rigid_follower.RigidFollowerModel, "controller"),
)
ALL_FMUS: tuple[FmuSpec, ...] = FMUS + ALTERNATIVE_FMUS


def _component_files(spec: FmuSpec, scan: Scan | None = None) -> list[Path]:
    """The files of ``components`` the FMU carries: what its script imports, and the parameter file
    (``scan``: what the check found for the FMUs before this one)."""
    return payload(["components.fmu.skin", spec.model_class.__module__], COMPONENTS_DIR, scan)


def _pythonfmu_files() -> list[Path]:
    return sorted(Path(pythonfmu.__file__).parent.glob("*.py"))


def _binaries() -> list[Path]:
    root = Path(pythonfmu.__file__).parent / "resources" / "binaries"
    return sorted(p for p in root.rglob("*") if p.suffix in (".so", ".dll", ".dylib"))


class SourceScan(Scan):
    """One check's look at the sources (:class:`.closure.Scan`) and each file's digest: the FMUs share
    most of their files (pythonfmu's binaries among them), each read and hashed once per check."""

    def __init__(self) -> None:
        super().__init__()
        self.digests: dict[Path, bytes] = {}

    def digest(self, path: Path) -> bytes:
        if path not in self.digests:
            self.digests[path] = hashlib.sha256(path.read_bytes()).digest()
        return self.digests[path]


def source_hash(spec: FmuSpec, scan: SourceScan | None = None) -> str:
    """Hash of everything that goes into the FMU (components, pythonfmu, binaries, the script name)."""
    scan = SourceScan() if scan is None else scan
    h = hashlib.sha256()
    h.update(f"{spec.key}:{spec.class_name}:{spec.script_name}:{pythonfmu.__version__}\n".encode())
    pythonfmu_dir = Path(pythonfmu.__file__).parent
    for base, files in (
        (COMPONENTS_DIR, _component_files(spec, scan)),
        (pythonfmu_dir, _pythonfmu_files() + _binaries()),
    ):
        for f in files:
            h.update(f.relative_to(base).as_posix().encode() + b"\0")
            h.update(scan.digest(f))
    return h.hexdigest()


def _script(spec: FmuSpec, digest: str) -> str:
    cls = spec.model_class
    return (
        f'"""FMU model script of {spec.class_name} (Traverse {VERSION}), written by `traverse build`.\n\n'
        f"{cls.description}.\n"
        f'The physics lives in the bundled `components` package; this file only names the model.\n"""\n'
        # pythonfmu 0.7.0's fmi2Instantiate re-executes this script in the module's namespace, then
        # Py_DECREFs that namespace (a borrowed reference): each instantiation drops one reference it never
        # owned, and the second instance of an FMU whose script defines no function frees the module dict
        # and segfaults the host. Every execution of the script gives one reference back.
        f'globals().setdefault("_pythonfmu_instantiate_refs", []).append(globals())\n'
        f"from components.fmu.skin import ModelSlave\n"
        f"from {cls.__module__} import {cls.__name__}\n\n\n"
        f"class {spec.class_name}(ModelSlave):\n"
        f"    model_class = {cls.__name__}\n"
        f'    source_hash = "{digest}"\n'
    )


def model_description(spec: FmuSpec, digest: str) -> bytes:
    """modelDescription.xml of the FMU (instantiating the slave class once, as pythonfmu's builder does)."""
    with tempfile.TemporaryDirectory(prefix="traverse_md_") as tmp:
        script = Path(tmp) / f"{spec.script_name}.py"
        script.write_text(_script(spec, digest))
        mod_name = f"_traverse_build_{spec.script_name}"
        loader_spec = importlib.util.spec_from_file_location(mod_name, script)
        if loader_spec is None or loader_spec.loader is None:
            raise RuntimeError(f"cannot import the FMU script {script}")
        module = importlib.util.module_from_spec(loader_spec)
        loader_spec.loader.exec_module(module)
        slave = getattr(module, spec.class_name)(instance_name="build", resources=tmp)
        xml = slave.to_xml()
    node = xml.find("CoSimulation")
    for option, value in _OPTIONS.items():
        node.set(option, str(value).lower())
    return parseString(tostring(xml, "UTF-8")).toprettyxml(encoding="UTF-8")


def build_fmu(spec: FmuSpec, fmu_dir: str | Path = DEFAULT_FMU_DIR) -> Path:
    """Write ``<fmu_dir>/<key>.fmu``; the same sources give the same bytes."""
    digest = source_hash(spec)
    entries: dict[str, bytes] = {"modelDescription.xml": model_description(spec, digest)}
    res = "resources/"
    entries[res + f"{spec.script_name}.py"] = _script(spec, digest).encode()
    entries[res + "slavemodule.txt"] = spec.script_name.encode()
    entries[BUILD_INFO] = json.dumps(
        {
            "source_hash": digest,
            "traverse_version": VERSION,
            "model": spec.class_name,
            "pythonfmu_version": pythonfmu.__version__,
        },
        indent=1,
    ).encode()
    for f in _pythonfmu_files():
        entries[res + "pythonfmu/" + f.name] = f.read_bytes()
    for f in _component_files(spec):
        entries[res + "components/" + f.relative_to(COMPONENTS_DIR).as_posix()] = f.read_bytes()
    bin_root = Path(pythonfmu.__file__).parent / "resources" / "binaries"
    for f in _binaries():
        rel = f.relative_to(bin_root)
        entries[f"binaries/{rel.parent.as_posix()}/{spec.class_name}{f.suffix}"] = f.read_bytes()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name in sorted(entries):
            info = zipfile.ZipInfo(name, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = (0o755 if name.startswith("binaries/") else 0o644) << 16
            z.writestr(info, entries[name])
    out = spec.path(Path(fmu_dir))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(buf.getvalue())
    return out


def built_hash(path: str | Path) -> str | None:
    """Source hash recorded in a built FMU, or None if it has none (not ours, or unreadable)."""
    try:
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read(BUILD_INFO))["source_hash"]
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError):
        return None


def stale_fmus(fmu_dir: str | Path = DEFAULT_FMU_DIR, specs=FMUS) -> list[tuple[FmuSpec, str]]:
    """(spec, reason) for every FMU of ``specs`` (default: the paper's six) that is missing or older than its
    sources."""
    out = []
    scan = SourceScan()  # every module's imports and every file's digest read once for all the FMUs
    for spec in specs:
        path = spec.path(fmu_dir)
        if not path.exists():
            out.append((spec, f"{path} is missing"))
        elif built_hash(path) != source_hash(spec, scan):
            out.append((spec, f"{path} is stale: its sources changed since it was built"))
    return out


def build_all(fmu_dir: str | Path = DEFAULT_FMU_DIR, *, only_stale: bool = False, specs=ALL_FMUS) -> list[Path]:
    """Build every FMU of ``specs`` (default: all, alternatives too), or only the missing/stale ones."""
    todo = [s for s, _ in stale_fmus(fmu_dir, specs)] if only_stale else list(specs)
    return [build_fmu(spec, fmu_dir) for spec in todo]


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(DEFAULT_FMU_DIR))
    p.add_argument("--check", action="store_true", help="only report stale FMUs (exit 1 if any)")
    a = p.parse_args(argv)
    if a.check:
        stale = stale_fmus(a.out, ALL_FMUS)
        for _, reason in stale:
            print(reason)
        return 1 if stale else 0
    for path in build_all(a.out):
        print(f"built {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
