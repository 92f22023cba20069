"""The results table: rows appended and flushed as cases finish, read back as a DataFrame."""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from components.problems import opened, read_json_object

from .spec import _LOG, META_NAME, RESULTS_NAME, SweepError, _canonical

# ---------------------------------------------------------------------------------------------------------
# the results table


def _cell(value) -> str:
    if isinstance(value, (dict, list, tuple)):
        return _canonical(value)
    if value is None:
        return ""
    if isinstance(value, float) and math.isnan(value):
        return ""
    return str(value)


# columns added to the table since its first layout: a table without them is continued without them
ADDED_COLUMNS = ("replayed",)
# text columns, read as text ("" where empty): pandas would make an all-empty one a float column of NaN
TEXT_COLUMNS = ("error", "replayed")


def read_table(source):
    """A results table (a path or an open text buffer) with its text columns as strings, "" where empty."""
    import pandas as pd

    df = pd.read_csv(source, dtype=dict.fromkeys(TEXT_COLUMNS, str))
    for c in TEXT_COLUMNS:
        if c in df.columns:
            df[c] = df[c].fillna("")
    return df


class ResultsFile:
    """``results.csv``: a header, then one row per finished case, appended and flushed as cases finish.

    The file is only ever appended to; a case run again (lost before, or rerun with other FMUs) gets a
    new row and the last row of a case id is the one that counts.
    """

    def __init__(self, path: str | Path, columns: Sequence[str]):
        self.path = Path(path)
        self.columns = list(columns)
        self._fh: TextIO | None = None
        self._writer: Any = None

    def existing(self) -> list[dict[str, str]]:
        """The rows already written; a torn last line (a sweep killed while writing) is cut off."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return []
        raw = self.path.read_bytes()
        # The header first, and the file left as it is unless it is this sweep's table: only a table of
        # ours may lose a torn last line (a file that is no results table at all once lost everything).
        first, newline, _ = raw.partition(b"\n")
        try:
            header = next(csv.reader([first.decode("utf-8")])) if newline else None
        except UnicodeDecodeError:
            header = None
        if header is None:
            raise SweepError(
                f"{self.path}: not a sweep results table (no first line naming its columns); use another --out "
                f"directory or remove the file"
            )
        if header == [c for c in self.columns if c not in ADDED_COLUMNS]:
            self.columns = header  # a table from before a column was added: appended to in its own layout
        if header != self.columns:
            raise SweepError(
                f"{self.path}: written by a sweep with other columns ({', '.join(header)}); "
                f"this sweep writes {', '.join(self.columns)}. Use another --out directory or "
                f"remove the file"
            )
        cut = raw.rfind(b"\n") + 1  # a torn last line may end inside a character: decoded without it
        try:
            text = raw[:cut].decode("utf-8")
        except UnicodeDecodeError as exc:
            raise SweepError(f"{self.path}: not UTF-8 text (byte {exc.start}), so not a sweep results table") from None
        if cut < len(raw):
            _LOG.warning("%s: dropping an incomplete last line (%d bytes)", self.path, len(raw) - cut)
            with open(self.path, "r+b") as fh:
                fh.truncate(cut)
        reader = csv.reader(io.StringIO(text, newline=""))
        next(reader)  # the header, read above
        return [dict(zip(header, r)) for r in reader if len(r) == len(header)]

    def append(self, row: Mapping[str, Any]) -> None:
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            new = not self.path.exists() or self.path.stat().st_size == 0
            self._fh = open(self.path, "a", newline="", encoding="utf-8")
            self._writer = csv.writer(self._fh, lineterminator="\n")
            if new:
                self._writer.writerow(self.columns)
        self._writer.writerow([_cell(row.get(c)) for c in self.columns])
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def read_results(path: str | Path):
    """A results table (``results.csv``, or its directory) as a DataFrame: the last row of each case."""
    path = Path(path)
    if path.is_dir():
        path = path / RESULTS_NAME
    if not path.exists():
        raise SweepError(f"{path}: results file not found")
    import pandas as pd

    try:
        with opened(path, SweepError, "sweep results table") as f:
            df = read_table(f)
    except pd.errors.EmptyDataError:
        raise SweepError(f"{path}: empty, so not a sweep results table") from None
    except pd.errors.ParserError as exc:
        raise SweepError(f"{path}: not a sweep results table ({' '.join(str(exc).split())})") from None
    if "case_id" not in df.columns:
        raise SweepError(f"{path}: not a sweep results table (no 'case_id' column)")
    df = df.drop_duplicates("case_id", keep="last")
    if "case" in df.columns:
        df = df.sort_values("case", kind="stable")
    if "error" not in df.columns:
        df["error"] = ""
    return df.reset_index(drop=True)


def read_meta(results_path: str | Path) -> dict:
    """The ``sweep.json`` beside a results table (axes, metrics), or {} without one."""
    p = Path(results_path)
    p = (p if p.is_dir() else p.parent) / META_NAME
    return read_json_object(p, SweepError, "sweep description") if p.exists() else {}
