"""Master names, as scenario files, SSP annotations and the command line spell them, and the check of a
master's options that every caller shares."""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

from components.problems import close_match

from ..errors import OrchestratorError
from .base import Algorithm
from .fixed_step import GaussSeidel, GaussSeidelExtrapolated, Jacobi, JacobiExtrapolated
from .iterative import GaussSeidelIterative, JacobiIterative

ALGORITHMS: dict[str, type[Algorithm]] = {
    cls.name: cls
    for cls in (Jacobi, GaussSeidel, JacobiExtrapolated, GaussSeidelExtrapolated, JacobiIterative, GaussSeidelIterative)
}


def options_of(algorithm: str) -> tuple[str, ...]:
    """The options (keyword arguments) the master ``algorithm`` takes, in its signature's order."""
    parameters = inspect.signature(ALGORITHMS[algorithm].__init__).parameters.values()
    return tuple(p.name for p in parameters if p.kind is inspect.Parameter.KEYWORD_ONLY)


def option_problems(algorithm: str, options: Mapping[str, Any]) -> list[str]:
    """Every problem of ``options`` for the known master ``algorithm``, before anything runs: each option
    it does not take (naming the closest it does, or all of them, and the masters that take it), then the
    values its class refuses of the others (one message listing them all). Empty when the master can be made
    with them."""
    takes = options_of(algorithm)
    problems = []
    for name in options:
        if name in takes:
            continue
        others = [a for a in ALGORITHMS if name in options_of(a)]
        own = (close_match(name, takes) or f" (its options: {', '.join(takes)})") if takes else " (it takes none)"
        where = f"; {' and '.join(others)} {'take' if len(others) > 1 else 'takes'} it" if others else ""
        problems.append(f"master option {name!r}: the master {algorithm} does not take it{own}{where}")
    try:
        ALGORITHMS[algorithm](**{k: v for k, v in options.items() if k in takes})
    except OrchestratorError as exc:
        problems.append(str(exc))
    return problems
