"""Ctrl-C in the command-line tools: one line, ``error: interrupted``, and exit status 130, at any moment.

Python's own handling (SIGINT raises ``KeyboardInterrupt`` wherever the main thread is) fails a
user twice: an interrupt that comes before a CLI's error handling is entered (while the interpreter
imports the package and numpy, torch or Warp) ends in a traceback and a death by signal; and a
library that catches ``BaseException`` (trimesh around its optional imports and in some methods)
swallows it, so the job runs on to exit 0.

:func:`install` replaces the SIGINT handler with one that records the interrupt and raises
``KeyboardInterrupt``; while an interrupt is recorded and not yet answered, it is raised again every
:data:`RETRY_S` seconds (through SIGALRM), so a swallowed raise only delays the exit; it is never
raised inside an import (a compiled library's module initialisation can abort on it), but within
:data:`IMPORT_POLL_S` of the import's end. The CLIs answer
it with :func:`interrupted_exit` (the one line, status 130), as does :func:`run_main` when a command
ends with an interrupt recorded. A further Ctrl-C once answered ends the process at once, with 130.
Each package installs it when it is the program being run (:func:`install_if_program`, the first
statement of its ``__init__``), so the handler is in place before any heavy import; until
:func:`run_main` starts, an interrupt is only recorded (a raise inside the package's import would end
in a traceback), and ``run_main`` answers it before the command starts.

The record lives in this module because signal dispositions are process-wide; nothing is installed
when a package is merely imported (a notebook, a test, a library user keeps Python's own handling).
Imports only the standard library.
"""

from __future__ import annotations

import os
import signal
import sys
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager

__all__ = ["RETRY_S", "held", "install", "install_if_program", "interrupted", "interrupted_exit", "run_main"]

RETRY_S = 1.0
"""Seconds between raises of an interrupt that code below swallowed."""

EXIT_STATUS = 130
"""Exit status after Ctrl-C (128 + SIGINT), as shells report it."""


class _Record:
    """What this process's SIGINT handler knows (a plain class: this module imports as little as it
    can, since it runs before everything else)."""

    installed = False
    pending = False
    """a SIGINT came and no CLI has answered it yet"""
    answered = False
    """the one line was printed; the process is on its way out"""
    closing = False
    """the command returned; the process is exiting"""
    deferred = False
    """installed while the package is imported: an interrupt is recorded, not raised, until run_main"""
    held = 0
    """depth of :func:`held` blocks: an interrupt is recorded and raised when the outermost ends"""


_RECORD = _Record()


IMPORT_POLL_S = 0.05
"""Seconds between looks, while an interrupt waits for an import to end."""


def _arm_retry(seconds: float = RETRY_S) -> None:
    if hasattr(signal, "setitimer"):
        signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, seconds)


def _importing(frame) -> bool:
    """Whether the interrupted code is inside an import (importlib's bootstrap on the stack): a
    ``KeyboardInterrupt`` raised there can land in a compiled library's module initialisation (a
    command's lazy ``import torch``) and abort the process instead of unwinding."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib"):
            return True
        frame = frame.f_back
    return False


def _on_sigint(signum, frame) -> None:
    if _RECORD.closing and not _RECORD.answered:
        os.write(2, b"error: interrupted\n")
    if _RECORD.answered or _RECORD.closing:
        os._exit(EXIT_STATUS)
    _RECORD.pending = True
    if _RECORD.deferred or _RECORD.held:
        return  # the package is still being imported (run_main answers it), or a held block raises it
    if _importing(frame):
        _arm_retry(IMPORT_POLL_S)  # raised within IMPORT_POLL_S of the import's end
        return
    _arm_retry()
    raise KeyboardInterrupt


def _on_alarm(signum, frame) -> None:
    if _RECORD.pending and not _RECORD.answered:
        if _importing(frame) or _RECORD.held:
            _arm_retry(IMPORT_POLL_S)
            return
        _arm_retry()
        raise KeyboardInterrupt


def install(*, deferred: bool = False) -> None:
    """Handle SIGINT as the module docstring says (from the main thread; a no-op elsewhere).

    Args:
        deferred: only record an interrupt (while a package is imported, where a raise would end
            in a traceback); a later call without it raises from then on.
    """
    if not _RECORD.installed:
        try:
            signal.signal(signal.SIGINT, _on_sigint)
        except ValueError:  # not the main thread: signals are not ours to handle
            return
        _RECORD.installed = True
        _default_unraisable = sys.unraisablehook

        def _unraisable(unraisable) -> None:
            # Our KeyboardInterrupt can land in code whose exceptions Python only reports (a weakref
            # callback, a finaliser): it is recorded and raised again by the retry, so say nothing.
            if isinstance(unraisable.exc_value, KeyboardInterrupt) and _RECORD.pending:
                return
            _default_unraisable(unraisable)

        sys.unraisablehook = _unraisable
    _RECORD.deferred = deferred


def install_if_program(package: str) -> None:
    """:func:`install` when ``package`` is the program being run (``python -m package`` or its
    console script), before the package imports anything heavy; else nothing."""
    argv = list(getattr(sys, "orig_argv", []))
    as_module = "-m" in argv and argv.index("-m") + 1 < len(argv) and argv[argv.index("-m") + 1] == package
    as_script = bool(sys.argv) and os.path.basename(sys.argv[0]) == package
    if as_module or as_script:
        install(deferred=True)


def begin_work() -> None:
    """The command's work starts (``sonarsim.core.errors.run_command``, after the CLI's imports and its
    argument parsing): from here a Ctrl-C raises ``KeyboardInterrupt``, and one recorded while the
    CLI was imported is raised now. Until then it is only recorded, because an exception raised
    inside the import of a compiled library (torch's bindings) can abort the process."""
    if not _RECORD.installed:
        return
    _RECORD.deferred = False
    if _RECORD.pending and not _RECORD.answered:
        _arm_retry()
        raise KeyboardInterrupt


@contextmanager
def held() -> Iterator[None]:
    """Hold a Ctrl-C for the block: it is recorded and raised as the block ends, so a few statements
    that must run together (create a staging folder and take the name that removes it) are never
    cut between them. Where nothing is installed (a test, a library user) it does nothing."""
    _RECORD.held += 1
    try:
        yield
    finally:
        _RECORD.held -= 1
    if _RECORD.installed and not _RECORD.held and not _RECORD.deferred and interrupted():
        _arm_retry()
        raise KeyboardInterrupt


def interrupted() -> bool:
    """Whether a Ctrl-C came (under :func:`install`) that no CLI has answered yet."""
    return _RECORD.pending and not _RECORD.answered


def interrupted_exit() -> int:
    """Answer an interrupt: stop the retries, print ``error: interrupted`` once on stderr, return 130."""
    if hasattr(signal, "setitimer") and _RECORD.installed:
        signal.setitimer(signal.ITIMER_REAL, 0)
    if not _RECORD.answered:
        _RECORD.answered = _RECORD.installed  # in-process callers (tests) may be interrupted again
        print("error: interrupted", file=sys.stderr, flush=True)
        if _RECORD.answered:
            # A Ctrl-C that lands in a library between making a coroutine and handing it to its event
            # loop (zarr's sync) leaves it never awaited; Python warns of it when it is collected at
            # exit. The interrupt abandoned it, and the one line above has said so.
            warnings.filterwarnings("ignore", message=r"coroutine .* was never awaited", category=RuntimeWarning)
    return EXIT_STATUS


def run_main(main: Callable[[], int]) -> None:
    """Run a CLI's ``main`` (imported inside it) and exit with its status; Ctrl-C at any moment,
    including a swallowed one, gives :func:`interrupted_exit`'s line and 130."""
    install(deferred=True)  # recorded, not raised, until the command's work begins (begin_work)
    try:
        status = main()
        if interrupted():
            status = interrupted_exit()
    except KeyboardInterrupt:
        status = interrupted_exit()
    _RECORD.closing = True
    if _RECORD.answered:
        # CPython records a KeyboardInterrupt that left any exec() of a string (the methods a
        # dataclass or namedtuple generates at import) and, at exit, kills the process with SIGINT
        # instead of returning our status, even though the interrupt was answered. Running one
        # literal statement through exec() resets that record (it is cleared before each such run).
        exec("None")
    sys.exit(status)
