"""Parameter-descriptor ranges shared by the steer nodes (simulator, replay, estimator)."""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange

__all__ = ['float_range', 'int_range']


def float_range(lower, upper) -> list:
    """Return a continuous ``floating_point_range`` for a ParameterDescriptor."""
    return [FloatingPointRange(from_value=float(lower), to_value=float(upper), step=0.0)]


def int_range(lower, upper) -> list:
    """Return an ``integer_range`` with step 1 for a ParameterDescriptor."""
    return [IntegerRange(from_value=int(lower), to_value=int(upper), step=1)]
