"""The command line's one error boundary: whatever a command raises becomes one message and an exit code.

:func:`guarded` runs a command (in the ``traverse`` process, or in the simulation process that
:mod:`orchestrator.supervise` starts for ``traverse run``, so that both report a failure the same way):
an interruption is 130 / 143 with the results kept, a failed simulation 1, bad input (a ``TraverseError``
or an unreadable file) 2, a bug 3 with one line (``--debug`` prints the traceback). What a command
changes of the process's logging for its own run it gives back after it (:func:`logger_levels`).
"""

from __future__ import annotations

import logging
import sys
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from components.errors import SimulationError, TraverseError

from .exit_codes import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_INTERNAL, EXIT_SIGINT, EXIT_SIGPIPE
from .interrupt import RunInterrupted


def guarded(name: str, command: Callable[[], int], *, debug: bool = False) -> int:
    """``command()``'s exit code, or the code of what it raised (printed to stderr as ``<name>: ...``)."""
    try:
        return command()
    except RunInterrupted as exc:
        print(f"{name}: {exc}; the results up to there are kept and marked", file=sys.stderr)
        return exc.exit_code
    except SimulationError as exc:
        print(f"{name}: simulation failed: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except TraverseError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # the reader of our output went away (`traverse inspect X | head`): as Unix tools do
        sys.stderr.close()
        return EXIT_SIGPIPE
    except OSError as exc:  # a file or directory that is not there, not readable, not writable
        where = f"{exc.filename}: " if exc.filename is not None else ""  # a socket's or a timeout's has none
        print(f"{name}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # a second Ctrl-C: abort at once
        print(f"{name}: aborted", file=sys.stderr)
        return EXIT_SIGINT
    except Exception as exc:  # noqa: BLE001 - the boundary: a bug is one line and exit 3, not a traceback
        if debug:
            traceback.print_exc()
        print(
            f"{name}: internal error ({type(exc).__name__}: {' '.join(str(exc).split())[:300]}); this is a bug "
            f"in Traverse: rerun with --debug for the traceback and report it",
            file=sys.stderr,
        )
        return EXIT_INTERNAL


@contextmanager
def logger_levels(levels: dict[str, int]) -> Iterator[None]:
    """The loggers' ``levels`` for one command, given back after it: a command also runs in a caller's
    process (the API, the tests), where a level left behind would silence the next run's messages."""
    loggers = {name: logging.getLogger(name) for name in levels}
    before = {name: logger.level for name, logger in loggers.items()}
    for name, logger in loggers.items():
        logger.setLevel(levels[name])
    try:
        yield
    finally:
        for name, logger in loggers.items():
            logger.setLevel(before[name])
