"""The ``traverse`` console script: start-up under signal handlers of its own.

Importing the command line (numpy, fmpy, the orchestrator) takes a few tenths of a second; a Ctrl-C then
would print a KeyboardInterrupt traceback. Here the signals are only recorded until the import is done;
one that came means the command ends at once, with the interrupted exit code and nothing written.
"""

from __future__ import annotations

import signal
import sys


def main() -> int:
    pending: list[int] = []
    previous = {
        s: signal.signal(s, lambda signum, frame: pending.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        from .cli import main as run
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if pending:
        print(
            f"traverse: interrupted by {signal.Signals(pending[0]).name} while starting; nothing was run",
            file=sys.stderr,
        )
        return 128 + pending[0]
    return run()


if __name__ == "__main__":
    sys.exit(main())
