"""The ``main`` of a steer node: init, construct, spin, shut down -- and stop cleanly.

The estimator, the controller and the simulator ran the same twenty lines;
:func:`run_node` is those lines once, so that every node starts, reports an
invalid configuration and stops in the same way.

Stopping.  SIGINT (Ctrl-C; a terminal and ``ros2 launch`` send it to the
whole process group, so a node often gets it twice) and SIGTERM end a node
with exit code 0 and no traceback, once or repeated.  rclpy's own signal
handlers shut the context down, which ends the spin; what Python would do on
top of that -- raise :class:`KeyboardInterrupt` wherever the main thread is,
also inside ``destroy_node`` while it waits for a fit to stop -- is replaced by
:func:`stop_signals`, which only records the signal.  It must be entered
before :func:`rclpy.init`, so that rclpy's handlers, which call the handler
they found, call it.
"""

from __future__ import annotations

import contextlib
import functools
import signal
import threading
from typing import Callable, Iterator, List, Optional, Sequence, Tuple, Type

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import (get_current_signal_handlers_options, SignalHandlerOptions,
                           uninstall_signal_handlers)

__all__ = ['CONFIG_ERROR_EXIT', 'STOP_SIGNALS', 'StopRequest', 'stop_signals', 'stop_requested',
           'quiet_stop', 'run_node']

#: Exit code of a node whose parameters are invalid (it logs why and does not start).
CONFIG_ERROR_EXIT = 1
#: The signals that stop a node or a steer program quietly.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

_active: List['StopRequest'] = []


class StopRequest:
    """The stop signals received while a :func:`stop_signals` block is active.

    Attributes
    ----------
    received : list of int
        Signal numbers, in order of arrival.
    installed : bool
        Whether the handlers were installed (only the main thread can).
    """

    def __init__(self):
        self.received: List[int] = []
        self.installed = False

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return bool(self.received)

    def _handle(self, signum, frame) -> None:
        self.received.append(signum)


@contextlib.contextmanager
def stop_signals(keep: bool = False) -> Iterator[StopRequest]:
    """Record SIGINT and SIGTERM instead of raising or terminating, while the block runs.

    Parameters
    ----------
    keep : bool
        Ignore the stop signals after the block (``SIG_IGN``: a program's
        main whose process ends next, so that a signal that arrives while the
        interpreter exits -- which resets Python-level handlers to the
        default -- does not kill it).  Otherwise the previous handlers are
        restored.

    Yields
    ------
    StopRequest
        What arrived.  Outside the main thread, or when a handler in place
        was not installed from Python (its previous handler could not be
        restored), nothing is installed (``installed`` false).

    Notes
    -----
    Enter it before :func:`rclpy.init`: rclpy's handlers then shut the
    context down and call this one.  A signal that arrives before rclpy's
    handlers are installed is only recorded: check ``requested`` after
    :func:`rclpy.init`.  rclpy's handlers are uninstalled at the start (left
    over from an earlier :func:`rclpy.init`: :func:`rclpy.try_shutdown` does
    not remove them) and at the end of the block: :func:`rclpy.init` does not
    install them again while it thinks they are there, and a SIGINT would no
    longer shut its context down.
    """
    request = StopRequest()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        if get_current_signal_handlers_options() != SignalHandlerOptions.NO:
            # left by an earlier rclpy.init (try_shutdown does not remove them): restore
            # what they replaced, or rclpy.init would not install them over ours
            uninstall_signal_handlers()
        previous = {signum: signal.getsignal(signum) for signum in STOP_SIGNALS}
        if any(handler is None for handler in previous.values()):
            previous = {}       # not Python's (rclpy's, say): leave them alone
    for signum in previous:
        signal.signal(signum, request._handle)
    request.installed = bool(previous)
    _active.append(request)
    try:
        yield request
    finally:
        _active.remove(request)
        if previous and get_current_signal_handlers_options() != SignalHandlerOptions.NO:
            uninstall_signal_handlers()     # installed by rclpy.init in the block
        for signum, handler in previous.items():
            signal.signal(signum, signal.SIG_IGN if keep else handler)


def stop_requested() -> bool:
    """Whether a stop signal arrived during the innermost active :func:`stop_signals` block."""
    return bool(_active) and _active[-1].requested


def quiet_stop(main: Callable[..., int]) -> Callable[..., int]:
    """Decorate a program's ``main(args=None)`` to run in a :func:`stop_signals` block.

    The stop signals stay ignored after it returns when ``args`` is None
    (the process's own command line: it exits next); with explicit arguments
    (tests, embedding) the previous handlers are restored.
    """
    @functools.wraps(main)
    def wrapper(args=None):
        with stop_signals(keep=args is None):
            return main(args)
    return wrapper


def run_node(make_node: Callable[[], 'rclpy.node.Node'],
             config_errors: Tuple[Type[BaseException], ...], name: str,
             args: Optional[Sequence[str]] = None, until_finished: bool = False) -> int:
    """Run one node on a single-threaded executor; return the process exit code.

    Parameters
    ----------
    make_node : callable
        Builds the node (after :func:`rclpy.init`).
    config_errors : tuple of exception types
        What ``make_node`` raises for invalid parameters: logged as
        ``invalid configuration: ...`` under the logger ``name``, exit
        :data:`CONFIG_ERROR_EXIT`.
    name : str
        The node's logger name.
    args : sequence of str, optional
        Command-line arguments for :func:`rclpy.init` (default: ``sys.argv``;
        then the process is about to end, and the stop signals stay ignored
        after the return: see :func:`quiet_stop`).
    until_finished : bool
        Spin until the node's ``finished`` event is set (a simulation that
        ends) instead of until shutdown.

    Returns
    -------
    int
        0 after SIGINT or SIGTERM (once or repeated, also while the node is
        made or destroyed), an external shutdown or the end
        (``until_finished``); :data:`CONFIG_ERROR_EXIT` for an invalid
        configuration.
    """
    with stop_signals(keep=args is None) as stop:
        rclpy.init(args=args)
        node = None
        try:
            if stop.requested:      # before rclpy's handlers were installed
                return 0
            try:
                node = make_node()
            except config_errors as exc:
                rclpy.logging.get_logger(name).error(f'invalid configuration: {exc}')
                return CONFIG_ERROR_EXIT
            except Exception:
                if stop.requested or not rclpy.ok():
                    return 0        # stopped while the node was being made
                raise
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            if until_finished:
                while rclpy.ok() and not node.finished.is_set():
                    executor.spin_once(timeout_sec=0.1)
            else:
                executor.spin()
            return 0
        except (KeyboardInterrupt, ExternalShutdownException):
            return 0
        except Exception:
            if stop.requested or not rclpy.ok():
                return 0            # the spin ended by the stop raised (a shut-down context)
            raise
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
