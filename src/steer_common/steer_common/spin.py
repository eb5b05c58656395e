"""The ``main`` of a steer node: init, construct, spin, shut down.

The estimator, the controller and the simulator ran the same twenty lines;
:func:`run_node` is those lines once, so that every node starts, reports an
invalid configuration and stops in the same way.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence, Tuple, Type

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

__all__ = ['CONFIG_ERROR_EXIT', 'run_node']

#: Exit code of a node whose parameters are invalid (it logs why and does not start).
CONFIG_ERROR_EXIT = 1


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
        Command-line arguments for :func:`rclpy.init` (default: ``sys.argv``).
    until_finished : bool
        Spin until the node's ``finished`` event is set (a simulation that
        ends) instead of until shutdown.

    Returns
    -------
    int
        0 after Ctrl-C, an external shutdown or the end (``until_finished``);
        :data:`CONFIG_ERROR_EXIT` for an invalid configuration.
    """
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = make_node()
        except config_errors as exc:
            rclpy.logging.get_logger(name).error(f'invalid configuration: {exc}')
            return CONFIG_ERROR_EXIT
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
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
