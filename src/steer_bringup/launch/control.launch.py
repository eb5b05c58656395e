"""Launch the simulator, the online estimator and the controller (three processes).

    ros2 launch steer_bringup control.launch.py
    ros2 launch steer_bringup control.launch.py mode:=automated hands_off:=true \
        profile:=fit.json

The loop of ``steer-demo --control``: the human drives; the estimator
publishes ``driver_profile`` (the current driver's accumulated profile, its
``accumulate`` default; each window's own fit on ``driver_profile/window``);
the controller takes each profile and adds its
assist torque (``steering/assist_torque``) to the column, in shared mode by
default (``authority`` x its torque).  Hands off and automated at run time::

    ros2 param set /controller profile "K_p=...,K_c=...,..."   # pin the last estimate
    ros2 param set /controller mode automated
    ros2 param set /simulator hands_off true

As fast as possible (``realtime_factor:=0.0``) the simulator publishes
``/clock`` (all nodes use it) and runs in lockstep with the controller (one
sample of latency, whatever the machine); in real time the assist arrives
as fast as the middleware carries it.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node


def generate_launch_description():
    """Return the simulator, the estimator and the controller with the launch arguments."""
    arguments = [
        DeclareLaunchArgument('driver', default_value='smooth'),
        DeclareLaunchArgument('scenario', default_value='mixed-road'),
        DeclareLaunchArgument('remnant_std', default_value='0.2'),
        DeclareLaunchArgument('duration', default_value='0.0',
                              description='simulated time [s]; 0 = forever'),
        DeclareLaunchArgument('realtime_factor', default_value='1.0',
                              description='0 = as fast as possible (with /clock, lockstep)'),
        DeclareLaunchArgument('hands_off', default_value='false',
                              description='the human lets go of the wheel'),
        DeclareLaunchArgument('window_s', default_value='60.0'),
        DeclareLaunchArgument('hop_s', default_value='10.0'),
        DeclareLaunchArgument('method', default_value='closed-loop'),
        DeclareLaunchArgument('mode', default_value='shared',
                              description='controller mode: shared or automated'),
        DeclareLaunchArgument('authority', default_value='0.5'),
        DeclareLaunchArgument('profile', default_value="''",
                              description="a fixed profile (file, name, K_p=..); '' = the "
                                          "estimator's driver_profile"),
    ]
    afap = PythonExpression(['float(', LaunchConfiguration('realtime_factor'), ') == 0.0'])
    simulator = {
        'driver': LaunchConfiguration('driver'),
        'scenario': LaunchConfiguration('scenario'),
        'remnant_std': LaunchConfiguration('remnant_std'),
        'duration': LaunchConfiguration('duration'),
        'realtime_factor': LaunchConfiguration('realtime_factor'),
        'hands_off': LaunchConfiguration('hands_off'),
        'wait_for_subscribers': 1,
    }
    estimator = {
        'window_s': LaunchConfiguration('window_s'),
        'hop_s': LaunchConfiguration('hop_s'),
        'method': LaunchConfiguration('method'),
    }
    controller = {
        'mode': LaunchConfiguration('mode'),
        'authority': LaunchConfiguration('authority'),
        'profile': LaunchConfiguration('profile'),
    }
    nodes = []
    for condition, sim_time in ((IfCondition(afap), True), (UnlessCondition(afap), False)):
        extra = {'use_sim_time': True} if sim_time else {}
        nodes += [
            Node(package='steer_sim', executable='simulator', name='simulator',
                 output='screen', condition=condition,
                 parameters=[dict(simulator, lockstep=sim_time)]),
            Node(package='steer_estimator', executable='estimator', name='estimator',
                 output='screen', condition=condition, parameters=[dict(estimator, **extra)]),
            Node(package='steer_controller', executable='controller', name='controller',
                 output='screen', condition=condition, parameters=[dict(controller, **extra)]),
        ]
    return LaunchDescription(arguments + nodes)
