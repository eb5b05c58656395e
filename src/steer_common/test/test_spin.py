"""steer_common.spin.run_node: the nodes' shared main."""

import os
import signal
import threading
import time

from steer_common.domains import domain_id as unique_domain_id
from rclpy.node import Node
import pytest
from steer_common.spin import CONFIG_ERROR_EXIT, run_node, stop_requested, stop_signals


class _BadParameters(ValueError):
    pass


def test_an_invalid_configuration_is_logged_and_exits_non_zero(monkeypatch, capfd):
    with unique_domain_id() as domain:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))

        def make_node():
            raise _BadParameters('window_s must be positive')

        assert run_node(make_node, (_BadParameters,), 'probe', ['probe']) == CONFIG_ERROR_EXIT
    assert 'invalid configuration: window_s must be positive' in capfd.readouterr().err


def test_until_finished_returns_when_the_node_finishes_and_destroys_it(monkeypatch):
    destroyed = []

    class Finishing(Node):
        def __init__(self):
            super().__init__('finishing_probe')
            self.finished = threading.Event()
            self.ticks = 0
            self.create_timer(0.01, self._tick)

        def _tick(self):
            self.ticks += 1
            if self.ticks == 5:
                self.finished.set()

        def destroy_node(self):
            destroyed.append(self.ticks)
            return super().destroy_node()

    with unique_domain_id() as domain:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
        assert run_node(Finishing, (_BadParameters,), 'probe', ['probe'],
                        until_finished=True) == 0
    assert destroyed and destroyed[0] >= 5


def test_an_error_that_is_not_a_configuration_error_propagates(monkeypatch):
    with unique_domain_id() as domain:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))

        def make_node():
            raise RuntimeError('a bug')

        try:
            run_node(make_node, (_BadParameters,), 'probe', ['probe'])
        except RuntimeError as exc:
            assert str(exc) == 'a bug'
        else:
            raise AssertionError('a RuntimeError from the constructor must not be swallowed')


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_stop_signal_while_spinning_and_again_while_destroying_returns_0(monkeypatch, signum):
    # The first signal ends the spin (rclpy shuts the context down); the second arrives
    # while destroy_node waits (the estimator waits for its fit process there): nothing
    # is raised, and the handlers of before are back afterwards.
    destroyed = []

    class Stopped(Node):
        def __init__(self):
            super().__init__('stopped_probe')
            self.create_timer(0.05, lambda: os.kill(os.getpid(), signum))

        def destroy_node(self):
            os.kill(os.getpid(), signum)
            time.sleep(0.2)             # a KeyboardInterrupt (or SIGTERM's exit) would hit here
            destroyed.append(stop_requested())
            return super().destroy_node()

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with unique_domain_id() as domain:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(domain))
        assert run_node(Stopped, (_BadParameters,), 'probe', ['probe']) == 0
    assert destroyed == [True]
    assert {s: signal.getsignal(s) for s in before} == before


def test_stop_signals_records_and_restores_or_keeps_them_ignored():
    before = signal.getsignal(signal.SIGINT)
    with stop_signals() as stop:
        assert stop.installed and not stop_requested()
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert stop.received == [signal.SIGINT] and stop_requested()
    assert signal.getsignal(signal.SIGINT) is before and not stop_requested()
    try:
        with stop_signals(keep=True):
            pass
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
