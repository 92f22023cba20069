"""The problem collector every reader uses: gather every problem of one input, then raise them at once.

A reader (scenario, sweep, slot contract, structure, SSP, parameter file) adds each problem it finds with
its location and keeps going; at the end ``raise_if_any`` raises the reader's own error type with all of
them, so one run of a command lists every mistake, not the first one.
"""

from __future__ import annotations

import difflib
import os
import stat
import tomllib
from collections.abc import Callable, Collection, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

from .errors import TraverseError


def close_match(word: str, options: Iterable[str], cutoff: float = 0.6) -> str:
    """ " (did you mean 'x'?)" for the closest of ``options``, or "" if none is close."""
    hint = difflib.get_close_matches(str(word), [str(o) for o in options], n=1, cutoff=cutoff)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


def repeated(names: Iterable[str]) -> list[str]:
    """The names that appear more than once, each once, in the order they first appear (a table's header with
    two columns of one name is ambiguous: which one is meant?)."""
    seen: set[str] = set()
    twice: dict[str, None] = {}
    for name in names:
        if name in seen:
            twice[name] = None
        seen.add(name)
    return list(twice)


@contextmanager
def opened(path: str | Path, error: type[TraverseError], what: str, *, newline: str | None = None) -> Iterator[TextIO]:
    """The file at ``path`` open as UTF-8 text, for reading it in pieces; what goes wrong opening or reading it
    (missing, a directory, unreadable, not UTF-8) is ``error`` naming the file and what is wrong with it
    (``what`` names the kind of file: "scenario file")."""
    try:
        with open(path, encoding="utf-8", newline=newline) as f:
            if stat.S_ISCHR(os.fstat(f.fileno()).st_mode):  # /dev/zero would be read until memory ran out
                raise error(f"{path}: a device, not a {what}")
            yield f
    except FileNotFoundError:
        raise error(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise error(f"{path}: a directory, not a {what}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start}), so not a {what}") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None


MAX_TEXT = 64 << 20  # characters of a text input (a scenario, a sweep, a parameter file: kilobytes in practice)


def read_text(path: str | Path, error: type[TraverseError], what: str) -> str:
    """The UTF-8 text of the file at ``path``, or ``error`` naming the file and what is wrong with it (see
    :func:`opened`)."""
    with opened(path, error, what) as f:
        text = f.read(MAX_TEXT + 1)
    if len(text) > MAX_TEXT:
        raise error(f"{path}: larger than {MAX_TEXT >> 20} MiB, so not a {what}")
    return text


def read_toml(path: str | Path, error: type[TraverseError], what: str) -> dict[str, Any]:
    """The TOML document at ``path``, or ``error`` naming the file and what is wrong with it (see
    :func:`read_text`; and not TOML)."""
    try:
        return tomllib.loads(read_text(path, error, what))
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML ({exc})") from None


def read_json_object(path: str | Path, error: type[TraverseError], what: str, shape: str = "") -> dict[str, Any]:
    """The JSON object in the file at ``path``, or ``error`` naming the file and what is wrong with it (see
    :func:`read_text`; not JSON; JSON but not an object: ``shape`` says what is expected instead)."""
    import json

    try:
        data = json.loads(read_text(path, error, what))
    except json.JSONDecodeError as exc:
        raise error(f"{path}: not a {what} (not JSON: {exc})") from None
    if not isinstance(data, dict):
        raise error(f"{path}: not a {what} (expected {shape or 'a JSON object'})")
    return data


class Problems(list[str]):
    """The problems of one input, in the order found, each naming where it is (a list of messages)."""

    def add(self, message: str) -> None:
        self.append(message)

    def unknown(self, where: str, name: str, options: Iterable[str], what: str = "key") -> None:
        """``where``: unknown ``what`` 'name', with the closest valid option when one is close."""
        self.append(f"{where}: unknown {what} {name!r}{close_match(name, options)}")

    def unknown_keys(self, where: str, table: dict, allowed: Collection[str]) -> None:
        """An unknown-key problem (with the closest allowed key, else the list of them) for each key of
        ``table`` (at ``where``) that is not in ``allowed``."""
        for key in table:
            if key not in allowed:
                hint = close_match(str(key), allowed) or f" (expected one of {', '.join(allowed)})"
                self.append(f"{where}.{key}: unknown key {key!r}{hint}")

    def tables(
        self, items: Iterable[tuple[str, Any]], allowed: Collection[str], at: Callable[[str], str] = str
    ) -> Iterator[tuple[str, dict]]:
        """``(where, table)`` for each of ``items`` (location, value) whose value is a table, its keys
        checked against ``allowed``; "expected a table" for the others. ``at`` turns a location into the
        text a problem starts with (a file name in front, say)."""
        for where, table in items:
            if not isinstance(table, dict):
                self.append(f"{at(where)}: expected a table")
                continue
            self.unknown_keys(at(where), table, allowed)
            yield where, table

    def message(self, source: object) -> str:
        """All of them in one message headed by their ``source`` (a file)."""
        return f"{source}: {len(self)} problem(s)\n  " + "\n  ".join(self)

    def raise_if_any(self, error: type[TraverseError], source: object) -> None:
        """Raise ``error`` (a TraverseError: message and ``problems``) with every problem, if there is one."""
        if self:
            raise error(self.message(source), problems=list(self))
