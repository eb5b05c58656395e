"""steer_common.spin.run_node: the nodes' shared main."""

import threading

from domain_coordinator import domain_id as unique_domain_id
from rclpy.node import Node
from steer_common.spin import CONFIG_ERROR_EXIT, run_node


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
