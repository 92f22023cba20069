"""The straight-line trims solved before, kept on disk: a run of a scenario it has trimmed before does not
import scipy.optimize (0.4 s of a 5 s ``traverse run``) or solve again.

A trim (:func:`components.tractor.trim`) is a pure function of the tractor's parameters, its gear and
throttle and the code that computes it. :class:`TrimCache` keeps its root, the two unknowns, under a key
hashing all of those: the parameters as JSON, and the source of every module in ``components/`` with the
numpy and scipy versions (a changed equation, or another MINPACK, is another key). Each entry is a small
JSON file of its own, written to a temporary name and renamed into place, so sweep workers trimming at
once never see half an entry; the float values are written as ``repr``, which reads back to the same bits.

An entry is trusted only when the residual of the equations at its root, computed again, is bit for bit
the residual it was stored with: a damaged, truncated or edited file, or one left by another machine,
counts as a miss (it is solved again and rewritten). Any problem with the folder (missing, read-only,
full) only costs the solve.

Where: ``$TRAVERSE_CACHE_DIR``, else ``$XDG_CACHE_HOME/traverse``, else ``~/.cache/traverse``; the
variable set to an empty string turns the cache off.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import logging
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

_LOG = logging.getLogger("traverse.trim_cache")
ENV = "TRAVERSE_CACHE_DIR"
FORMAT = 1  # of an entry file; another format is another key


def default_folder() -> Path | None:
    """The cache folder the environment names (None: the cache is off)."""
    chosen = os.environ.get(ENV)
    if chosen is not None:
        return Path(chosen) if chosen else None
    base = os.environ.get("XDG_CACHE_HOME")
    if not base:
        try:
            base = str(Path.home() / ".cache")
        except RuntimeError:  # no home directory to be found: no cache
            return None
    return Path(base) / "traverse"


def _code_fingerprint() -> str:
    """The source of every module of the physics package, and the numerical libraries' versions."""
    import numpy

    h = hashlib.sha256(f"format {FORMAT} numpy {numpy.__version__}".encode())
    spec = importlib.util.find_spec("scipy")  # its version file, without importing scipy
    folders = (spec.submodule_search_locations or ()) if spec is not None else ()
    for folder in folders:
        version = Path(folder) / "version.py"
        if version.is_file():
            h.update(version.read_bytes())
    for module in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(module.name.encode())
        h.update(module.read_bytes())
    return h.hexdigest()


class TrimCache:
    """Roots of trims by key, in ``folder`` (see the module docstring); ``folder`` None: always a miss."""

    def __init__(self, folder: Path | None | Callable[[], Path | None] = default_folder):
        self._folder = folder
        self._fingerprint: str | None = None  # computed once per process, on the first use
        self.hits = self.misses = 0

    @property
    def folder(self) -> Path | None:
        return self._folder() if callable(self._folder) else self._folder

    def key(self, what: dict[str, Any]) -> str:
        if self._fingerprint is None:
            self._fingerprint = _code_fingerprint()
        text = json.dumps(what, sort_keys=True, default=repr)
        return hashlib.sha256(f"{self._fingerprint}\n{text}".encode()).hexdigest()

    def solve(
        self,
        what: dict[str, Any],
        residual: Callable[[list[float]], list[float]],
        solve: Callable[[], list[float]],
    ) -> list[float]:
        """The root for ``what``: the stored one if ``residual`` at it is bit for bit the stored residual,
        else ``solve()``'s, then stored (with its residual)."""
        folder = self.folder
        path = None if folder is None else folder / f"trim-{self.key(what)}.json"
        if path is not None:
            root = self._read(path, residual)
            if root is not None:
                self.hits += 1
                return root
        self.misses += 1
        root = [float(v) for v in solve()]
        if path is not None:
            self._write(path, root, residual(root))
        return root

    @staticmethod
    def _read(path: Path, residual: Callable[[list[float]], list[float]]) -> list[float] | None:
        try:
            entry = json.loads(path.read_text(encoding="utf-8"))
            root = [float(v) for v in entry["root"]]
            stored = [float(v) for v in entry["residual"]]
        except FileNotFoundError:
            return None
        except (OSError, ValueError, TypeError, KeyError, UnicodeDecodeError) as exc:
            _LOG.debug("trim cache entry %s unreadable (%s): solving again", path, exc)
            return None
        if not all(math.isfinite(v) for v in root):
            return None
        try:
            again = [float(v) for v in residual(root)]
        except Exception as exc:  # noqa: BLE001 - a root of the wrong length, or one the equations refuse
            _LOG.debug("trim cache entry %s does not fit the equations (%s): solving again", path, exc)
            return None
        if again != stored:
            _LOG.debug("trim cache entry %s does not reproduce its residual: solving again", path)
            return None
        return root

    @staticmethod
    def _write(path: Path, root: list[float], residual: list[float]) -> None:
        values = {"root": [repr(float(v)) for v in root], "residual": [repr(float(v)) for v in residual]}
        text = json.dumps({"format": FORMAT, **values})
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".trim-", suffix=".tmp")
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as f:
                    f.write(text)
                os.replace(tmp, path)
            except BaseException:
                os.unlink(tmp)
                raise
        except OSError as exc:
            _LOG.debug("trim cache %s not written (%s)", path, exc)
