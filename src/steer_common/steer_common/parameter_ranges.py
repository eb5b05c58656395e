"""Parameter descriptors shared by the steer nodes: ranges, declaration from a table."""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange

__all__ = ['float_range', 'int_range', 'double_parameters', 'coerce_to_double',
           'declare_parameter_table']


def float_range(lower, upper) -> list:
    """Return a continuous ``floating_point_range`` for a ParameterDescriptor."""
    return [FloatingPointRange(from_value=float(lower), to_value=float(upper), step=0.0)]


def int_range(lower, upper) -> list:
    """Return an ``integer_range`` with step 1 for a ParameterDescriptor."""
    return [IntegerRange(from_value=int(lower), to_value=int(upper), step=1)]


def double_parameters(table: dict) -> tuple:
    """Return the names of ``table``'s parameters whose default is a float."""
    return tuple(name for name, (default, *_rest) in table.items() if isinstance(default, float))


def coerce_to_double(param, names):
    """Make an integer value of a double parameter a double (``-p window_s:=20``, ``param set``).

    Parameters
    ----------
    param : rclpy.parameter.Parameter
    names : collection of str
        The double parameters (:func:`double_parameters`).
    """
    from rclpy.parameter import Parameter
    if param.name in names and param.type_ == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    return param


def declare_parameter_table(node, table: dict) -> dict:
    """Declare every parameter of ``table`` on ``node``; return their values.

    Parameters
    ----------
    node : rclpy.node.Node
    table : dict
        ``name -> (default, description, descriptor fields, changeable at run time)``;
        a parameter not changeable at run time is declared read-only.  Integer
        command-line overrides of double parameters are made doubles first.

    Returns
    -------
    dict
        ``name -> value`` after the overrides.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    doubles = double_parameters(table)
    for name in doubles:
        override = node._parameter_overrides.get(name)
        if override is not None:
            node._parameter_overrides[name] = coerce_to_double(override, doubles)
    for name, (default, text, extra, runtime) in table.items():
        descriptor = ParameterDescriptor(name=name, description=text, **extra)
        if not runtime:
            descriptor.read_only = True
        node.declare_parameter(name, default, descriptor)
    return {name: node.get_parameter(name).value for name in table}
