"""A results file read while the run writes it: the figure drawer's head start (:mod:`orchestrator.figures`).

The drawer waits beside the step loop for the finished CSV, and reading the paper's 3000 rows took 0.06 s
of the figures' time after the loop. :class:`ResultsTail` reads the complete lines written since it last
looked, so that after the run only the last rows are left. It is only a head start, never a second
reader with rules of its own: :meth:`ResultsTail.columns` gives exactly what
:func:`orchestrator.plots.read_results` gives for the finished file, or None, and then the caller reads
the file as always. None wherever that reader must judge the file (a header that is not a results file's,
a row of the wrong length, a value that is not a number, a last line without its newline) and wherever
the file is not the one read so far: the bytes read are hashed as they are read, and at the end the
file's first bytes must hash the same (a retried run rewrites the CSV from its start, with the same
header and rows that differ in a last digit).
"""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from .plots import ResultColumns, skipped


class ResultsTail:
    """``advance()`` reads what was written since the last call; ``columns()`` the finished file's columns
    ``time`` and those ``choose(header)`` names, as :func:`orchestrator.plots.read_results` reads them, or
    None (see the module docstring)."""

    def __init__(self, path: str | Path, choose: Callable[[list[str]], Iterable[str]]):
        self.path = Path(path)
        self._choose = choose
        self._offset = 0  # bytes read: every complete line before it
        self._digest = hashlib.blake2b()
        self._columns: ResultColumns | None = None  # from the header on
        self.usable = True

    def advance(self) -> None:
        if not self.usable:
            return
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                chunk = f.read()
        except OSError:  # not there yet
            return
        end = chunk.rfind(b"\n") + 1
        if end == 0:
            return
        self._offset += end
        self._digest.update(chunk[:end])
        try:
            # split at the newlines only, as the csv module reading the whole file does (not splitlines())
            self._read(csv.reader(chunk[: end - 1].decode("utf-8").split("\n")))
        except (ValueError, UnicodeDecodeError, csv.Error):  # a value, or a file, the full reader must judge
            self.usable = False

    def _read(self, rows) -> None:
        for r in rows:
            if skipped(r):
                continue
            if self._columns is None:
                if r[0] != "time":
                    raise ValueError("not a results file")
                self._columns = ResultColumns(r, self._choose)
            elif self._columns.add(r) is not None:
                raise ValueError("a row the full reader reports")

    def columns(self) -> dict[str, np.ndarray] | None:
        """The columns of the file as it is now, finished (None: read it as always)."""
        self.advance()
        if not self.usable or self._columns is None:
            return None
        try:
            with open(self.path, "rb") as f:
                head = f.read(self._offset)
                rest = f.read(1)
        except OSError:
            return None
        if rest or hashlib.blake2b(head).digest() != self._digest.digest():
            return None  # a last line without its newline, or not the file read so far
        return self._columns.arrays()
