"""Launch the closed-loop simulator and the online estimator (two processes).

    ros2 launch steer_bringup demo.launch.py
    ros2 launch steer_bringup demo.launch.py realtime_factor:=0.0 duration:=150.0

The same loop as ``steer-demo`` (which runs both nodes in one process, here
where ``ros2 launch`` is not available).  As fast as possible
(``realtime_factor:=0.0``) the simulator publishes ``/clock`` and both nodes
use it.  The estimator keeps its ``accumulate`` default: ``driver_profile``
carries the current driver's accumulated profile, ``driver_profile/window``
each window's own fit.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    """Return the simulator and the estimator with the launch arguments."""
    arguments = [
        DeclareLaunchArgument('driver', default_value='smooth'),
        DeclareLaunchArgument('switch_driver', default_value='tight'),
        DeclareLaunchArgument('switch_time', default_value='60.0'),
        DeclareLaunchArgument('scenario', default_value='curvy-road'),
        DeclareLaunchArgument('remnant_std', default_value='0.2'),
        DeclareLaunchArgument('duration', default_value='0.0',
                              description='simulated time [s]; 0 = forever'),
        DeclareLaunchArgument('realtime_factor', default_value='1.0',
                              description='0 = as fast as possible (with /clock)'),
        DeclareLaunchArgument('batch_size', default_value='3'),
        DeclareLaunchArgument('window_s', default_value='30.0'),
        DeclareLaunchArgument('hop_s', default_value='5.0'),
        DeclareLaunchArgument('output', default_value='both'),
        DeclareLaunchArgument('model', default_value='full'),
        DeclareLaunchArgument('method', default_value='closed-loop'),
    ]
    afap = PythonExpression(['float(', LaunchConfiguration('realtime_factor'), ') == 0.0'])
    simulator = Node(
        package='steer_sim', executable='simulator', name='simulator', output='screen',
        parameters=[{
            'driver': LaunchConfiguration('driver'),
            'switch_driver': LaunchConfiguration('switch_driver'),
            'switch_time': LaunchConfiguration('switch_time'),
            'scenario': LaunchConfiguration('scenario'),
            'remnant_std': LaunchConfiguration('remnant_std'),
            'duration': LaunchConfiguration('duration'),
            'realtime_factor': LaunchConfiguration('realtime_factor'),
            'batch_size': LaunchConfiguration('batch_size'),
            'wait_for_subscribers': 1,
        }])
    estimator_parameters = {
        'window_s': LaunchConfiguration('window_s'),
        'hop_s': LaunchConfiguration('hop_s'),
        'output': LaunchConfiguration('output'),
        'model': LaunchConfiguration('model'),
        'method': LaunchConfiguration('method'),
    }
    # as fast as possible, the estimator follows /clock (use_sim_time)
    estimator_sim_time = Node(
        package='steer_estimator', executable='estimator', name='estimator', output='screen',
        parameters=[dict(estimator_parameters, use_sim_time=True)],
        condition=IfCondition(afap))
    estimator = Node(
        package='steer_estimator', executable='estimator', name='estimator', output='screen',
        parameters=[estimator_parameters],
        condition=UnlessCondition(afap))
    return LaunchDescription(arguments + [simulator, estimator_sim_time, estimator])
