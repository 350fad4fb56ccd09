"""What every command line of the package shares: exit statuses and the one-line error message.

Exit statuses (the same meaning in ``amv-sim``, ``amv-stability`` and ``amv-tune``)

:data:`EXIT_OK` (0)
    The command did its job (a stability report is written whatever its verdict).
:data:`EXIT_FAILURE` (1)
    It could not: the analysis failed, no feasible gain set was found, the
    bundled model has not been generated.
:data:`EXIT_BAD_INPUT` (2)
    Bad input (an option value, a model, scenario or gains file); the error
    line names the option or field and the value.  Nothing is run.
:data:`EXIT_DIVERGED` (3)
    The simulation diverged (the log up to that point is still written).

Errors are reported by :func:`print_error` as one line on stderr,
``error: <message>``, at most :data:`MAX_ERROR_CHARS` characters long;
:class:`Parser` turns argparse's usage errors into :class:`BadInput` so that
they are reported the same way.
"""

from __future__ import annotations

import argparse
import sys
from typing import IO

__all__ = [
    "EXIT_OK",
    "EXIT_FAILURE",
    "EXIT_BAD_INPUT",
    "EXIT_DIVERGED",
    "EXIT_INTERRUPTED",
    "EXIT_TERMINATED",
    "Terminated",
    "interruptible",
    "MAX_ERROR_CHARS",
    "BadInput",
    "Parser",
    "error_line",
    "print_error",
    "parse_command_line",
]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 3
#: Interrupted (Ctrl-C, SIGINT): 128 + 2, as a shell reports it.
EXIT_INTERRUPTED = 130
#: Terminated (SIGTERM): 128 + 15.
EXIT_TERMINATED = 143


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every ``finally`` runs (children stopped, partial files removed)."""


def _on_sigterm(signum, frame):
    raise Terminated()

#: Longest error line printed (prefix included).  Messages name the offending value with its
#: ``repr``; a bad field holding a large array would otherwise print megabytes on one line.
MAX_ERROR_CHARS = 500


class BadInput(Exception):
    """Bad command-line input; the message is the one line printed before exit status :data:`EXIT_BAD_INPUT`."""


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line (no usage block) and raise :class:`BadInput`."""

    def error(self, message: str):  # noqa: D102 - argparse hook
        raise BadInput(f"{message} (see --help)")


def error_line(message: object, *, prog: str | None = None, limit: int = MAX_ERROR_CHARS) -> str:
    """The one-line form of an error message: ``[prog: ]error: message``.

    Line breaks become spaces.  A line longer than ``limit`` keeps its start
    (the option or field and the beginning of the value) and its end (what is
    wrong with it); the middle is replaced by ``... [N characters omitted] ...``.

    Parameters
    ----------
    message : object
        The message (an exception is printed as its ``str``).
    prog : str, optional
        Program name to put in front (``python -m amv_codegen.sim: error: ...``).
    limit : int, optional
        Maximum length of the returned line, >= 80.

    Returns
    -------
    str
        The line, without a trailing newline.
    """
    text = " ".join(str(message).splitlines())
    line = f"{prog}: error: {text}" if prog else f"error: {text}"
    limit = max(int(limit), 80)
    if len(line) <= limit:
        return line
    # the marker's width depends on the count it shows; 50 characters cover any count
    room = limit - 50
    head, tail = line[: room * 2 // 3], line[len(line) - (room - room * 2 // 3):]
    omitted = len(line) - len(head) - len(tail)
    return f"{head} ... [{omitted} characters omitted] ... {tail}"


def interruptible(prog: str):
    """Decorate a command line's ``main``: Ctrl-C and SIGTERM end it with one line, no traceback.

    Exit status :data:`EXIT_INTERRUPTED` (130) for Ctrl-C, :data:`EXIT_TERMINATED` (143) for
    SIGTERM.  SIGTERM is turned into an exception in the main thread for the call, so the
    writers' ``finally`` blocks run as for Ctrl-C: the figure workers and other forked children
    are stopped and reaped before the process exits, and write nothing afterwards.  What was
    being written is left as its own protocol says (a run directory marked ``INCOMPLETE``, a
    sweep that ``--resume`` continues).
    """
    import functools
    import signal
    import threading

    def wrap(main):
        @functools.wraps(main)
        def run(*args, **kwargs):
            previous = None
            if threading.current_thread() is threading.main_thread():
                previous = signal.signal(signal.SIGTERM, _on_sigterm)
            try:
                return main(*args, **kwargs)
            except KeyboardInterrupt:
                print_error("interrupted (Ctrl-C); what was being written is left marked incomplete", prog=prog)
                return EXIT_INTERRUPTED
            except Terminated:
                print_error("terminated (SIGTERM); what was being written is left marked incomplete", prog=prog)
                return EXIT_TERMINATED
            finally:
                if previous is not None:
                    signal.signal(signal.SIGTERM, previous)
        return run
    return wrap


def print_error(message: object, *, prog: str | None = None, stream: IO[str] | None = None) -> None:
    """Print :func:`error_line` of ``message`` on ``stream`` (default ``sys.stderr``)."""
    print(error_line(message, prog=prog), file=sys.stderr if stream is None else stream)


def parse_command_line(parser: argparse.ArgumentParser, argv: list[str] | None, *,
                       prog: str | None = None) -> tuple[argparse.Namespace | None, int]:
    """Parse ``argv`` the way every command of the package does.

    Returns ``(args, EXIT_OK)``, or ``(None, status)`` when there is nothing to
    run: a usage error (reported by :func:`print_error` as one line, status
    :data:`EXIT_BAD_INPUT`) or ``--help``/``--version`` (argparse's own status,
    0).  Callers write ``args, status = parse_command_line(parser, argv)`` and
    return ``status`` when ``args`` is None.
    """
    try:
        return parser.parse_args(argv), EXIT_OK
    except BadInput as exc:
        print_error(exc, prog=prog)
        return None, EXIT_BAD_INPUT
    except SystemExit as exc:  # --help
        return None, int(exc.code or 0)
