"""The problem collector every reader uses: gather every problem of one input, then raise them at once.

A reader (scenario, sweep, slot contract, structure, SSP, parameter file) adds each problem it finds with
its location and keeps going; at the end ``raise_if_any`` raises the reader's own error type with all of
them, so one run of a command lists every mistake, not the first one.
"""
from __future__ import annotations

import difflib
from collections.abc import Iterable

from .errors import TraverseError


def close_match(word: str, options: Iterable[str], cutoff: float = 0.6) -> str:
    """" (did you mean 'x'?)" for the closest of ``options``, or "" if none is close."""
    hint = difflib.get_close_matches(word, list(options), n=1, cutoff=cutoff)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


class Problems(list[str]):
    """The problems of one input, in the order found, each naming where it is (a list of messages)."""

    def add(self, message: str) -> None:
        self.append(message)

    def unknown(self, where: str, name: str, options: Iterable[str], what: str = "key") -> None:
        """``where``: unknown ``what`` 'name', with the closest valid option when one is close."""
        self.append(f"{where}: unknown {what} {name!r}{close_match(name, options)}")

    def message(self, source: object) -> str:
        """All of them in one message headed by their ``source`` (a file)."""
        return f"{source}: {len(self)} problem(s)\n  " + "\n  ".join(self)

    def raise_if_any(self, error: type[TraverseError], source: object) -> None:
        """Raise ``error`` (a TraverseError: message and ``problems``) with every problem, if there is one."""
        if self:
            raise error(self.message(source), problems=list(self))
