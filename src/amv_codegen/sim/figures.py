"""The figures of a run drawn in other processes, so that matplotlib never slows the run down.

:class:`FigureWorker` is the process ``amv-sim`` forks first: it imports
matplotlib (:mod:`amv_codegen.sim.plots`) while the run goes on, then draws
the figures while :func:`amv_codegen.sim.rundir.write_run` writes the log.
:func:`_fork`, :func:`_join` and :func:`_kill` run one writer in a forked
child (``write_run`` writes ``log.npz`` and the figures that way when it has
no worker); :func:`_can_fork` says where forking is safe.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping

from amv_codegen.sim.runfiles import FIGURE_INPUTS

__all__ = ["FigureWorker"]


class FigureWorker:
    """A process forked early that imports matplotlib while this one runs, then draws a run's figures.

    ``amv-sim`` starts one before it loads the model: the child imports
    :mod:`amv_codegen.sim.plots` (~0.3 s of CPU, matplotlib) and warms up its
    mathtext parser on the other core while this process imports the simulator
    and runs; :func:`write_run` then sends it the arrays the figures read
    (:data:`FIGURE_INPUTS`, pickled to a temporary file whose name goes
    through a pipe) and the partial paths to write, and writes ``log.npz``
    meanwhile.  The worker draws the last figure
    itself and the others in forked children of its own, and answers which
    files it wrote.  It runs in its own process group, so that :meth:`close`
    stops it with its children; it exits by itself when this process closes
    the pipe (or exits) without sending anything.

    Only started where :func:`_can_fork` (POSIX fork, not macOS, two or more
    cores, no other thread); otherwise :attr:`alive` is False and
    :func:`write_run` draws the figures as without a worker.
    """

    def __init__(self) -> None:
        self.pid: int | None = None
        self._to_child = self._from_child = -1
        self._payload: str | None = None
        if not _can_fork():
            return
        r_req, w_req = os.pipe()
        r_ans, w_ans = os.pipe()
        pid = os.fork()
        if pid == 0:  # the worker: never return into the caller's code
            code = 1
            try:
                os.close(w_req)
                os.close(r_ans)
                os.setpgid(0, 0)
                code = _figure_worker(r_req, w_ans)
            finally:
                os._exit(code)
        os.close(r_req)
        os.close(w_ans)
        self.pid, self._to_child, self._from_child = pid, w_req, r_ans

    @property
    def alive(self) -> bool:
        """The worker was started and has not been closed."""
        return self.pid is not None

    def submit(self, result, paths: Mapping[str, Path]) -> bool:
        """Send the figures to draw: ``result``'s :data:`FIGURE_INPUTS` and ``{figure file: partial path}``.

        Returns False (nothing sent) when the worker is gone.
        """
        import pickle
        from types import SimpleNamespace

        if not self.alive:
            return False
        tracks = getattr(result, "reference", None) is not None
        view = SimpleNamespace(**{k: (getattr(result, k, None) if tracks or not k.endswith("_ref") else None)
                                  for k in FIGURE_INPUTS})
        import tempfile

        # through a file, so that this process goes on at once even while the worker still imports
        # matplotlib (a pipe takes 64 KB before it blocks); the worker removes it once read
        try:
            fd, name = tempfile.mkstemp(prefix="amv-figures-", suffix=".pickle")
            self._payload = name
            with os.fdopen(fd, "wb") as fh:
                pickle.dump((view, {k: str(v) for k, v in paths.items()}), fh, protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(self._to_child, "wb", closefd=True) as fh:
                self._to_child = -1
                fh.write(name.encode("utf-8"))
        except OSError:  # no temporary file, or the worker died: the figures are drawn here
            self.close()
            return False
        return True

    def wait(self) -> dict[str, bool]:
        """Wait for the worker's answer: ``{figure file: written}`` (empty if it died)."""
        if not self.alive:
            return {}
        try:
            with os.fdopen(self._from_child, "rb", closefd=True) as fh:
                self._from_child = -1
                answer = fh.read()
            pid, self.pid = self.pid, None
            os.waitpid(pid, 0)
            drawn = json.loads(answer.decode("utf-8")) if answer else {}
        except (OSError, ValueError):
            self.close()
            return {}
        return {str(k): bool(v) for k, v in drawn.items()} if isinstance(drawn, dict) else {}

    def close(self) -> None:
        """Stop the worker and its children if still running, reap it, close the pipes (idempotent)."""
        import signal

        if self._payload is not None:
            Path(self._payload).unlink(missing_ok=True)
            self._payload = None
        for fd in (self._to_child, self._from_child):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._to_child = self._from_child = -1
        if self.pid is not None:
            pid, self.pid = self.pid, None
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                _kill(pid)
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:
                pass


def _figure_worker(request_fd: int, answer_fd: int) -> int:
    """The worker's life: import and warm up plots, read one request, draw, answer; its exit status."""
    import pickle

    import amv_codegen.sim.plots as plots

    plots.warm_up()
    with os.fdopen(request_fd, "rb") as fh:
        payload = fh.read().decode("utf-8")
    if not payload:  # closed without a request: nothing to draw
        return 0
    with open(payload, "rb") as fh:
        view, paths = pickle.load(fh)
    os.unlink(payload)
    makers = plots.figure_makers(view)
    names = [n for n in paths if n in makers]
    children = {n: _fork(lambda p, make=makers[n]: make(view, p), Path(paths[n])) for n in names[:-1]}
    drawn = {}
    for name in names[-1:]:
        try:
            makers[name](view, Path(paths[name]))
            drawn[name] = True
        except Exception:  # noqa: BLE001 - the caller draws it again and reports its error
            drawn[name] = False
    for name, pid in children.items():
        _, status = os.waitpid(pid, 0)
        drawn[name] = os.waitstatus_to_exitcode(status) == 0 and Path(paths[name]).is_file()
    with os.fdopen(answer_fd, "wb") as fh:
        fh.write(json.dumps(drawn).encode("utf-8"))
    return 0


def _can_fork() -> bool:
    """Whether figures may be drawn in forked children: POSIX fork (not macOS), 2+ cores, one thread.

    With another thread alive, a child could inherit a lock that thread held and
    never return; the figures are then drawn one after the other here.
    """
    import sys
    import threading

    return (hasattr(os, "fork") and sys.platform != "darwin" and (os.cpu_count() or 1) > 1
            and threading.active_count() == 1)


def _fork(make: Callable[[Path], Any], path: Path) -> int:
    """Start ``make(path)`` in a forked child; its pid (exit status 0: written, 1: failed)."""
    pid = os.fork()
    if pid == 0:  # the child: never return into the caller's code, never run its exit handlers
        code = 1
        try:
            make(path)
            code = 0
        finally:
            os._exit(code)
    return pid


def _join(pid: int, make: Callable[[Path], Any], path: Path) -> None:
    """Wait for the child writing ``path``; if it failed, write ``path`` here (so its error is raised here)."""
    _, status = os.waitpid(pid, 0)
    if os.waitstatus_to_exitcode(status) != 0 or not path.is_file():
        make(path)


def _kill(pid: int) -> None:
    """Stop a child of :func:`_fork` (if still running) and reap it."""
    import signal

    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass
