"""The replay's reader of a results CSV: only the columns it draws, and how the file ends.

A results CSV (``orchestrator.observers.CsvRecorder``) is a header (``time``, then ``<instance>.<variable>``),
one row per recorded communication point, and, when the run did not end normally, a last line
``# run stopped at ...`` / ``# run interrupted by ...``: the run is then incomplete, and the replay shows it
up to there and says so. A file cut inside a row (a copy that stopped half way) is not a results file:
:class:`ResultsCsvError` names the line and what it expected, as for any other malformed content.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from components.errors import TraverseError
from components.problems import repeated


class ResultsCsvError(TraverseError, ValueError):
    """A results CSV the replay cannot read (the message names the file, the line and what was expected)."""


@dataclass(frozen=True)
class ResultsTable:
    """The columns read from a results CSV (``columns[name]``, one value per row) and how the file ended:
    ``marker`` is its last ``#`` line without the ``# `` (None: the run ended normally)."""

    path: Path
    header: tuple[str, ...]
    time: np.ndarray
    columns: dict[str, np.ndarray]
    marker: str | None


def read_columns(path: Path, choose: Callable[[tuple[str, ...]], Sequence[str]]) -> ResultsTable:
    """``time`` and the columns ``choose(header)`` names of the results CSV ``path``. ``ResultsCsvError`` if the
    file is not one, lacks a chosen column, or has a row that is not as many numbers as the header names."""
    lines, whole = _lines(path)
    header = tuple(_fields(lines[0]))
    if header[0] != "time":
        raise ResultsCsvError(f"{path}: not a results file (its first line must name the columns, 'time' first)")
    if twice := repeated(header):
        raise ResultsCsvError(f"{path}: the column(s) {', '.join(twice)} named more than once: which is meant?")
    wanted = list(choose(header))
    missing = [n for n in wanted if n not in header]
    if missing:
        raise ResultsCsvError(f"{path}: missing the column(s) {', '.join(missing)}")
    index = [0, *(header.index(n) for n in wanted)]
    rows: list[list[float]] = []
    row_lines: list[int] = []
    marker = None
    last = len(lines)
    for number, line in enumerate(lines[1:], 2):
        if marker is not None:
            raise ResultsCsvError(f"{path}: line {number}: a row after the line '# {marker}'")
        if line.startswith("#"):
            marker = line[1:].strip()
            continue
        fields = _fields(line)
        if len(fields) != len(header):
            cut = " (the file is cut off inside this row)" if number == last and not whole else ""
            raise ResultsCsvError(
                f"{path}: line {number}: {len(fields)} values, the header names {len(header)} columns{cut}"
            )
        try:
            rows.append([float(fields[i]) for i in index])
            row_lines.append(number)
        except ValueError:
            _raise_for_the_field_that_is_not_a_number(path, number, [(header[i], fields[i]) for i in index])
    data = np.array(rows, dtype=float).reshape(-1, len(index))
    bad = np.argwhere(~np.isfinite(data))
    if len(bad):  # a pose that is not a number cannot be drawn (nor fed to Algorithm 1)
        row, k = bad[0]
        raise ResultsCsvError(f"{path}: line {row_lines[row]}: {header[index[k]]} = {data[row, k]} is not finite")
    time = data[:, 0]
    if not np.all(np.diff(time) > 0):
        raise ResultsCsvError(f"{path}: the times do not increase from row to row")
    return ResultsTable(path, header, time, {n: data[:, k] for k, n in enumerate(wanted, 1)}, marker)


def _fields(line: str) -> list[str]:
    if '"' in line:  # a quoted String value: only the csv module knows where its fields end
        return next(csv.reader([line]), [""])
    return line.split(",")


def _lines(path: Path) -> tuple[list[str], bool]:
    """The lines of ``path`` and whether its last one is whole (ends with a newline, as the recorder writes)."""
    if path.is_char_device():  # /dev/zero would be read until memory ran out
        raise ResultsCsvError(f"{path}: a device, not a results CSV")
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ResultsCsvError(f"{path}: no such results file") from None
    except IsADirectoryError:
        raise ResultsCsvError(f"{path}: is a directory, not a results CSV") from None
    except UnicodeDecodeError:
        raise ResultsCsvError(f"{path}: not a results file (not UTF-8 text)") from None
    if not text:
        raise ResultsCsvError(f"{path}: empty, not a results file")
    lines = text.split("\n")
    whole = lines[-1] == ""
    if whole:
        lines.pop()
    return [line.removesuffix("\r") for line in lines], whole


def _raise_for_the_field_that_is_not_a_number(path: Path, line: int, fields: list[tuple[str, str]]) -> None:
    for name, text in fields:
        try:
            float(text)
        except ValueError:
            raise ResultsCsvError(f"{path}: line {line}: {name} = {text!r} is not a number") from None
