"""The problem collector every reader uses: gather every problem of one input, then raise them at once.

A reader (scenario, sweep, slot contract, structure, SSP, parameter file) adds each problem it finds with
its location and keeps going; at the end ``raise_if_any`` raises the reader's own error type with all of
them, so one run of a command lists every mistake, not the first one.
"""
from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Iterator


def close_match(word: str, options: Iterable[str], cutoff: float = 0.6) -> str:
    """" (did you mean 'x'?)" for the closest of ``options``, or "" if none is close."""
    hint = difflib.get_close_matches(word, list(options), n=1, cutoff=cutoff)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


class Problems:
    """An ordered list of problem messages, each naming where it is."""

    def __init__(self, items: Iterable[str] = ()):
        self.items: list[str] = list(items)

    def add(self, message: str) -> None:
        self.items.append(message)

    def extend(self, messages: Iterable[str]) -> None:
        self.items.extend(messages)

    def unknown(self, where: str, name: str, options: Iterable[str], what: str = "key") -> None:
        """``where``: unknown ``what`` 'name', with the closest valid option when one is close."""
        self.items.append(f"{where}: unknown {what} {name!r}{close_match(name, options)}")

    def __bool__(self) -> bool:
        return bool(self.items)

    def __len__(self) -> int:
        return len(self.items)

    def __iter__(self) -> Iterator[str]:
        return iter(self.items)

    def raise_if_any(self, make_error: Callable[[list[str]], BaseException]) -> None:
        """Raise ``make_error(problems)`` if any problem was added."""
        if self.items:
            raise make_error(list(self.items))
