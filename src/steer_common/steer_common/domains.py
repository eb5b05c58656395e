"""A ROS domain id for a test or a bench run that no recent run on this machine used.

:func:`domain_id` is :func:`domain_coordinator.domain_id` (a domain reserved
by binding a port, so that runs at the same time never share one) with a
different choice of *which* free domain: domain_coordinator's default tries
1, 2, 3, ... from 1 in every call, so consecutive tests all run on domain 1.
A process that was killed (SIGKILL, a crash) does not say goodbye to DDS
discovery: its publishers and subscriptions stay in the graph of its domain
until their lease runs out (Fast DDS: 20 s).  The next test on that domain
then sees them: a subscription count that is satisfied before the node under
test has subscribed (its first samples are sent to nobody), a second
publisher on a topic.  Here the domains are taken in turn, 1 to 100, across
all processes of the machine (a counter in the temporary directory, under an
``flock``), so a domain comes back only after a hundred others were used.

Only the selector is written here: domain_coordinator takes a selector but
keeps no state between calls or processes.
"""

import contextlib
import fcntl
import os
import tempfile

import domain_coordinator

__all__ = ['domain_id', 'COUNTER_FILE']

#: The counter shared by every process of the machine (the next domain to try).
COUNTER_FILE = os.path.join(tempfile.gettempdir(), 'steer_ros_domain_next')

#: Domains 1..100: domain_coordinator's range (its ports are 32768 + domain).
_DOMAINS = 100


def _next_domain() -> int:
    """Return the next domain in turn (1..100) and advance the shared counter."""
    with open(COUNTER_FILE, 'a+') as counter:
        fcntl.flock(counter, fcntl.LOCK_EX)
        counter.seek(0)
        text = counter.read().strip()
        turn = int(text) if text.isdigit() else os.getpid()
        counter.seek(0)
        counter.truncate()
        counter.write(str((turn + 1) % _DOMAINS))
    return turn % _DOMAINS + 1


@contextlib.contextmanager
def domain_id():
    """Reserve a ROS domain id (1..100) that no other process holds, in turn.

    Yields
    ------
    int
        The domain id; reserved (its domain_coordinator port bound) until the
        ``with`` block ends.

    Raises
    ------
    RuntimeError
        When all 100 domains are held (domain_coordinator's error).
    """
    with domain_coordinator.domain_id(selector=_next_domain) as domain:
        yield domain
