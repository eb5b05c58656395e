"""steer_common.domains.domain_id: free domains in turn, not domain 1 every time."""

import socket

import domain_coordinator.impl
import pytest
from steer_common import domains


def test_consecutive_reservations_take_different_domains_in_turn():
    taken = []
    for _ in range(5):
        with domains.domain_id() as domain:
            taken.append(domain)
    assert all(1 <= d <= 100 for d in taken)
    assert len(set(taken)) == 5           # domain_coordinator's default: 1, 1, 1, 1, 1
    steps = {(b - a) % 100 for a, b in zip(taken, taken[1:])}
    assert steps <= set(range(1, 10))     # in turn (a step over a domain another process holds)


def test_a_reserved_domain_is_held_and_skipped_by_the_next_reservation():
    with domains.domain_id() as first:
        probe = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        with pytest.raises(OSError):      # its port is bound: other processes skip it
            probe.bind(('', domain_coordinator.impl.PORT_BASE + first))
        probe.close()
        with domains.domain_id() as second:
            assert second != first


def test_an_unreadable_counter_starts_over_instead_of_failing(tmp_path, monkeypatch):
    counter = tmp_path / 'counter'
    counter.write_text('not a number')
    monkeypatch.setattr(domains, 'COUNTER_FILE', str(counter))
    with domains.domain_id() as domain:
        assert 1 <= domain <= 100
    assert counter.read_text().isdigit()
