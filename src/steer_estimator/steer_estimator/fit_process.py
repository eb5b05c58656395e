"""Fits in a child process: the engine beside busy Python code without sharing its GIL.

:class:`FitProcess` is a drop-in ``fit_function`` of
:class:`~steer_estimator.online.OnlineEstimator` (what the ``estimator`` node
uses by default, parameter ``fit_isolation``): each call sends the window, the
settings and the starts to one long-lived child process, which runs
:func:`steer_estimator.estimation.fit` and sends the result back.

Why.  A fit is thousands of short numpy calls, each of which releases and
re-takes the GIL.  In a thread beside CPU-bound Python (nodes composed into
one process, a simulator running faster than real time) every re-take waits
for the other thread's switch interval (5 ms): measured in ``bench/soak.py``'s
one-process loop, a 20 s window that fits in 0.3 s alone took 5 to 9 s of wall
time, and most windows were skipped or fitted late.  In the child the same
fits took about 2 s at the same load, on 2 cores.

Why hand-written (about 100 lines over a socket pair) rather
than :class:`concurrent.futures.ProcessPoolExecutor`: a fit must be
cancellable while it runs (the node's shutdown, through the progress
callback) and a pool cannot stop a running task without killing its private
workers; the GA's per-generation progress is relayed here as well, so the
caller's ``progress`` sees what it sees in a thread.

The child is a new interpreter, ``python -m steer_estimator.fit_process``
with the parent's ``sys.path``, talking over a socket pair framed by
:class:`multiprocessing.connection.Connection`.  Not ``fork``: the parent has
DDS threads.  Not :mod:`multiprocessing`'s ``spawn`` either: it re-runs the
parent's main script in the child, so a user script that makes the node
without an ``if __name__ == '__main__':`` guard would fail (checked).  The
child runs in a session of its own, so the SIGINT and SIGTERM sent to the
node's process group (Ctrl-C, ``ros2 launch``) do not reach it, also while it
imports the engine: the parent stops it (:meth:`FitProcess.close`), and it
exits when the parent's end of the socket closes.  A child that dies is
reported as :class:`FitProcessError` for that fit and started anew for the
next.
"""

from __future__ import annotations

import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection
from typing import Callable, Optional

__all__ = ['FitProcess', 'FitProcessError', 'FIT_ISOLATIONS', 'START_TIMEOUT']

#: Values of the ``estimator`` node's ``fit_isolation`` parameter.
FIT_ISOLATIONS = ('process', 'thread')
#: Seconds a new child may take to import the engine and say it is ready.
START_TIMEOUT = 120.0
#: Seconds between checks that the child is still alive while a fit runs.
_POLL = 0.1


class FitProcessError(RuntimeError):
    """The fit process could not be started, or died during a fit."""


def _portable(exc: BaseException) -> BaseException:
    """Return ``exc`` if it survives pickling, else a FitProcessError naming it."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: B902 -- any unpicklable exception is reported by name
        return FitProcessError(f'{type(exc).__name__}: {exc}')


def _serve(conn) -> None:
    """Serve fits in the child: ``(args, kwargs)`` in, ``(kind, payload)`` out."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        from .estimation import fit
    except BaseException as exc:  # noqa: B902 -- reported to the parent, then exit
        try:
            conn.send(('error', _portable(exc)))
        except OSError:
            pass
        return
    try:
        conn.send(('ready', os.getpid()))
    except OSError:                     # the parent is gone already (BrokenPipeError)
        return

    def progress(generation, generations, best_cost):
        # (a parent that is gone raises OSError here: the fit ends, the send below returns)
        conn.send(('progress', (generation, generations, best_cost)))

    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return                      # the parent is gone
        if request is None:
            return
        args, kwargs = request
        if kwargs.pop('_progress', False):
            kwargs['progress'] = progress
        try:
            reply = ('result', fit(*args, **kwargs))
        except BaseException as exc:  # noqa: B902 -- every failure goes back to the caller
            reply = ('error', _portable(exc))
        try:
            conn.send(reply)
        except OSError:                 # the parent is gone (BrokenPipeError)
            return


class FitProcess:
    """:func:`steer_estimator.estimation.fit` run in one long-lived child process.

    Calling it is calling ``fit(data, settings, initial=, truth=, progress=,
    hint=)``: the same arguments, the same result (it is the same function,
    with the same seed), the same exceptions (those that cannot be pickled
    become :class:`FitProcessError` with their name and message).  One fit
    runs at a time; concurrent calls wait for each other.

    Parameters
    ----------
    start_timeout : float
        Seconds the child may take to start and import the engine.

    Notes
    -----
    ``progress(generation, generations, best_cost)`` is called in the
    caller's thread for every GA generation of the child.  If it raises, the
    child is stopped at once (the fit cancelled) and the exception
    propagates; the next call starts a new child.
    """

    def __init__(self, start_timeout: float = START_TIMEOUT):
        self._start_timeout = float(start_timeout)
        self._lock = threading.Lock()
        self._process: Optional[subprocess.Popen] = None
        self._conn: Optional[Connection] = None
        self._ready = False
        self._launched_at = 0.0
        #: Children started so far (a new one after each death or cancellation).
        self.starts = 0

    # ------------------------------------------------------------------ lifecycle
    @property
    def pid(self) -> Optional[int]:
        """The child's process id, ``None`` when none is running."""
        process = self._process
        return process.pid if process is not None and process.poll() is None else None

    def launch(self) -> None:
        """Start the child without waiting for it (the first fit waits until it is ready).

        Raises
        ------
        FitProcessError
            When the interpreter cannot be started at all.
        """
        with self._lock:
            self._launch()

    def start(self) -> None:
        """Start the child now (else at the first fit) and wait until it is ready.

        Raises
        ------
        FitProcessError
            When it does not start within ``start_timeout`` or fails to import
            the engine.
        """
        with self._lock:
            self._ensure_started()

    def _launch(self) -> None:
        if self._process is not None and self._process.poll() is None:
            return
        self._discard()
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        env['PYTHONPATH'] = os.pathsep.join(
            [p for p in sys.path if p] + ([env['PYTHONPATH']] if env.get('PYTHONPATH') else []))
        try:
            process = subprocess.Popen(
                [sys.executable, '-m', 'steer_estimator.fit_process', str(theirs.fileno())],
                pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL,
                start_new_session=True)
        except OSError as exc:
            ours.close()
            raise FitProcessError(f'the fit process could not be started: {exc}') from None
        finally:
            theirs.close()
        self._process, self._conn = process, Connection(ours.detach())
        self._ready = False
        self._launched_at = time.monotonic()
        self.starts += 1

    def _ensure_started(self) -> None:
        self._launch()
        if self._ready:
            return
        process, parent = self._process, self._conn
        wait = max(0.0, self._start_timeout - (time.monotonic() - self._launched_at))
        try:
            kind, payload = parent.recv() if parent.poll(wait) else (None, None)
        except (EOFError, OSError):
            try:
                code = process.wait(5.0)
            except subprocess.TimeoutExpired:
                code = None
            self._discard()
            raise FitProcessError(f'the fit process exited while starting (exit code {code})')
        if kind is None:
            self._discard()
            raise FitProcessError(f'the fit process did not start within '
                                  f'{self._start_timeout:g} s')
        if kind != 'ready':
            self._discard()
            raise FitProcessError(f'the fit process could not load the engine: {payload}')
        self._ready = True

    def _discard(self) -> None:
        """Stop and forget the child (if any), at once."""
        conn, process = self._conn, self._process
        self._conn = self._process = None
        if conn is not None:
            conn.close()
        if process is not None:
            if process.poll() is None:
                process.terminate()
                try:
                    process.wait(5.0)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait(5.0)

    def close(self, timeout: float = 5.0) -> None:
        """Stop the child: asked to exit, terminated after ``timeout`` seconds.

        A fit running in another thread is cancelled (it raises
        :class:`FitProcessError`).
        """
        conn, process = self._conn, self._process
        if conn is not None and process is not None and process.poll() is None and \
                self._lock.acquire(blocking=False):
            try:
                conn.send(None)
                process.wait(timeout)
            except (BrokenPipeError, OSError, subprocess.TimeoutExpired):
                pass
            finally:
                self._lock.release()
        self._discard()

    def __enter__(self) -> 'FitProcess':
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ fitting
    def __call__(self, data, settings=None, initial=None, truth=None,
                 progress: Optional[Callable[[int, int, float], None]] = None, hint=None):
        """Run ``fit`` in the child (see the class docstring); return its :class:`FitResult`."""
        kwargs = {'initial': initial, 'truth': truth, 'hint': hint,
                  '_progress': progress is not None}
        with self._lock:
            self._ensure_started()
            conn, process = self._conn, self._process
            try:
                conn.send(((data, settings), kwargs))
            except (BrokenPipeError, OSError) as exc:
                self._discard()
                raise FitProcessError(f'the fit process is gone ({exc})') from None
            while True:
                try:
                    ready = conn.poll(_POLL)
                    message = conn.recv() if ready else None
                except (EOFError, OSError):
                    message = None
                    ready = True
                if message is None:
                    if ready or process.poll() is not None:
                        try:
                            code = process.wait(1.0)
                        except subprocess.TimeoutExpired:
                            code = None
                        self._discard()
                        raise FitProcessError(f'the fit process died during the fit '
                                              f'(exit code {code})')
                    continue
                kind, payload = message
                if kind == 'progress':
                    try:
                        progress(*payload)
                    except BaseException:
                        self._discard()      # the fit is cancelled: a new child next time
                        raise
                elif kind == 'result':
                    return payload
                else:
                    raise payload


def _main(argv=None) -> int:
    """Run the child: ``python -m steer_estimator.fit_process FD`` (FD: its socket)."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1 or not argv[0].isdigit():
        print('usage: python -m steer_estimator.fit_process FD (started by FitProcess, '
              'with its end of a socket pair)', file=sys.stderr)
        return 2
    # the module's importable twin, not __main__: the exceptions sent back must unpickle
    from steer_estimator import fit_process
    conn = Connection(int(argv[0]))
    try:
        fit_process._serve(conn)
    finally:
        conn.close()
    return 0


if __name__ == '__main__':
    sys.exit(_main())
