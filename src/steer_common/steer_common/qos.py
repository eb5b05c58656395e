"""QoS profiles of the steer topics, shared by every steer node.

Only :mod:`rclpy.qos` is imported here, so that any node can use the same
profiles (``from steer_common.qos import SIGNAL_QOS, PROFILE_QOS``).

``SIGNAL_QOS`` -- ``road/curvature``, ``vehicle/lateral_error``,
``steering/torque``, ``steering/wheel_angle``, ``steering/assist_torque``
    Sensor-data style: BEST_EFFORT, VOLATILE (a late or lost sample is not
    resent; the newest data matter), but KEEP_LAST with depth 1000 instead of
    the sensor-data preset's 5, so that a subscriber in the same process can
    absorb the bursts of the as-fast-as-possible mode (one timer tick
    publishes a batch of samples) without the middleware overwriting samples
    before they are taken.  A BEST_EFFORT subscription matches both
    best-effort and reliable publishers, so subscribe to signals with this
    profile (the simulator's ``steering/assist_torque`` subscription does).

``PROFILE_QOS`` -- ``driver_profile``, ``driver_profile/ground_truth``
    RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 10: every profile arrives, and a
    subscriber that joins late still gets the last ones (the current ground
    truth).  A subscriber must not ask for more than this (a TRANSIENT_LOCAL
    subscription needs a TRANSIENT_LOCAL publisher; RELIABLE needs RELIABLE);
    subscribing with exactly this profile is always compatible.

``CLOCK_QOS`` -- ``/clock`` (as-fast-as-possible mode only)
    KEEP_LAST 1, BEST_EFFORT, VOLATILE: rclcpp's ``ClockQoS``; rclpy's and
    rclcpp's time sources subscribe ``/clock`` best effort.

``DIAGNOSTICS_QOS`` -- ``/diagnostics``
    RELIABLE, VOLATILE, KEEP_LAST 10 (the default profile, as
    diagnostic_updater publishers use; the aggregator subscribes reliably).
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ['SIGNAL_QOS', 'PROFILE_QOS', 'CLOCK_QOS', 'DIAGNOSTICS_QOS', 'SIGNAL_DEPTH']

#: History depth of the signal topics (samples kept per topic and endpoint).
SIGNAL_DEPTH = 1000

#: Signals: best effort, volatile, keep last 1000.
SIGNAL_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=SIGNAL_DEPTH,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: Driver profiles: reliable, transient local, keep last 10.
PROFILE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: /clock: keep last 1, best effort, volatile (rclcpp ClockQoS).
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: /diagnostics: reliable, volatile, keep last 10.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
