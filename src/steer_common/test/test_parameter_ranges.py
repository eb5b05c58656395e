"""steer_common.parameter_ranges: declaring a node's parameter table."""

import rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from steer_common.parameter_ranges import (coerce_to_double, declare_parameter_table,
                                           double_parameters, float_range)

TABLE = {
    'window_s': (30.0, 'window [s]', {'floating_point_range': float_range(5.0, 600.0)}, True),
    'model': ('full', 'model', {}, False),
    'seed': (0, 'seed', {}, True),
}


def test_integer_overrides_of_doubles_become_doubles_and_fixed_ones_are_read_only():
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=0)
    try:
        node = Node('table_probe', context=context,
                    parameter_overrides=[Parameter('window_s', value=20),
                                         Parameter('seed', value=3)])
        try:
            values = declare_parameter_table(node, TABLE)
            assert values == {'window_s': 20.0, 'model': 'full', 'seed': 3}
            assert isinstance(values['window_s'], float)
            assert node.describe_parameter('model').read_only
            assert not node.describe_parameter('window_s').read_only
            assert not node.set_parameters([Parameter('model', value='simplified')])[0].successful
            assert not node.set_parameters([Parameter('window_s', value=1.0)])[0].successful
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_coerce_to_double_only_touches_integer_values_of_double_parameters():
    doubles = double_parameters(TABLE)
    assert doubles == ('window_s',)
    assert coerce_to_double(Parameter('window_s', value=20), doubles).value == 20.0
    assert coerce_to_double(Parameter('window_s', value=20), doubles).type_ == \
        Parameter.Type.DOUBLE
    assert coerce_to_double(Parameter('seed', value=3), doubles).type_ == Parameter.Type.INTEGER
