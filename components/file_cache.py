"""What is derived from a file, kept while the file is unchanged: the one cache class of the project.

A :class:`FileCache` maps a file (its resolved path, modification time and size) and an optional extra
key to the value computed from it: a changed file is read again, an unchanged one never twice. Each use
is an explicit, named object (the parsed parameter file, the declared ranges, the FMU descriptions, file
hashes) with ``clear()``; nothing else in the project keeps module-level state of this kind but the
trims' disk cache (:mod:`components.trim_cache`), which outlives the process.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Generic, TypeVar

T = TypeVar("T")


class FileCache(Generic[T]):
    """``get(path, compute)``: ``compute(path)`` once per version of the file (and ``extra`` key)."""

    def __init__(self, what: str):
        self.what = what  # what it holds, for a reader of the code and a debugger
        self._values: dict[tuple, T] = {}

    def get(self, path: str | Path, compute: Callable[[Path], T], extra: Hashable = None) -> T:
        """The value for the file as it is now. ``path.stat()`` errors (a missing file) propagate."""
        p = Path(path)
        st = p.stat()
        key = (str(p.resolve()), st.st_mtime_ns, st.st_size, extra)
        if key not in self._values:
            self._values[key] = compute(p)
        return self._values[key]

    def clear(self) -> None:
        self._values.clear()

    def __len__(self) -> int:
        return len(self._values)
