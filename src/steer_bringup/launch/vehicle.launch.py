"""Launch the estimator (and optionally the controller) on a car's or a driving simulator's topics.

    ros2 launch steer_bringup vehicle.launch.py
    ros2 launch steer_bringup vehicle.launch.py params_file:=my_car.yaml \
        torque_topic:=/my_car/steering_torque wheel_angle_topic:=/my_car/steering_angle \
        curvature_topic:=/my_car/road_curvature lateral_error_topic:=/my_car/lateral_error
    ros2 launch steer_bringup vehicle.launch.py controller:=true \
        assist_topic:=/my_car/assist_torque

No simulator: the four signals (``steer_msgs/ScalarStamped``, SI units, the
sample time in ``header.stamp``) come from the car or the driving simulator,
on the topics named by the ``*_topic`` arguments (the nodes' own names are
the defaults), and, where the car has them, its speed and the sensors the
observer fuses (yaw rate, heading error, lateral acceleration).  Parameters
come from ``params_file``, a ``ros__parameters`` YAML with an ``estimator:``
and a ``controller:`` section (default: the package's ``config/vehicle.yaml``;
``config/defaults.yaml`` lists every parameter with its default).
``use_sim_time:=true`` for a driving simulator that publishes ``/clock``.  The
controller (``controller:=true``) takes the estimator's profiles and
publishes its assist torque on ``assist_topic``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

#: launch argument -> (the topic name in the nodes, what it carries)
TOPICS = {
    'curvature_topic': ('road/curvature', 'road curvature ahead [1/m] (input)'),
    'lateral_error_topic': ('vehicle/lateral_error', 'lateral error [m], left positive (input)'),
    'torque_topic': ('steering/torque', "the driver's steering-wheel torque [N m] (input)"),
    'wheel_angle_topic': ('steering/wheel_angle', 'steering-wheel angle [rad] (input)'),
    'speed_topic': ('vehicle/speed', 'vehicle speed [m/s] (optional input)'),
    'yaw_rate_topic': ('vehicle/yaw_rate', 'yaw rate [rad/s] (optional input)'),
    'heading_error_topic': ('vehicle/heading_error', 'heading error [rad] (optional input)'),
    'lateral_acceleration_topic': ('vehicle/lateral_acceleration',
                                   'lateral acceleration [m/s^2] (optional input)'),
    'profile_topic': ('driver_profile', "the estimator's steer_msgs/DriverProfile: the "
                                        "current driver's accumulated profile (accumulate, "
                                        "the default; else each window's fit) (output; the "
                                        "controller's input)"),
    'profile_window_topic': ('driver_profile/window',
                             "the estimator's own fit of each accepted window, "
                             "steer_msgs/DriverProfile (output)"),
    'status_topic': ('estimator/status', "the estimator's steer_msgs/EstimatorStatus (output)"),
    'assist_topic': ('steering/assist_torque', "the controller's assist torque [N m] (output)"),
}
OPTIONAL_TOPICS = ('speed_topic', 'yaw_rate_topic', 'heading_error_topic',
                   'lateral_acceleration_topic')
ESTIMATOR_TOPICS = ('curvature_topic', 'lateral_error_topic', 'torque_topic',
                    'wheel_angle_topic', 'profile_topic', 'profile_window_topic',
                    'status_topic') + OPTIONAL_TOPICS
CONTROLLER_TOPICS = ('curvature_topic', 'lateral_error_topic', 'wheel_angle_topic',
                     'profile_topic', 'assist_topic') + OPTIONAL_TOPICS


def _remappings(names):
    return [(TOPICS[name][0], LaunchConfiguration(name)) for name in names]


def generate_launch_description():
    """Return the estimator and the optional controller with the launch arguments."""
    arguments = [
        DeclareLaunchArgument(
            'params_file',
            default_value=PathJoinSubstitution([FindPackageShare('steer_bringup'), 'config',
                                                'vehicle.yaml']),
            description='ros__parameters YAML of the estimator and the controller'),
        DeclareLaunchArgument('controller', default_value='false',
                              description='also start the controller'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='follow /clock (a driving simulator)'),
    ] + [DeclareLaunchArgument(name, default_value=topic, description=what)
         for name, (topic, what) in TOPICS.items()]
    parameters = [LaunchConfiguration('params_file'),
                  {'use_sim_time': LaunchConfiguration('use_sim_time')}]
    estimator = Node(
        package='steer_estimator', executable='estimator', name='estimator', output='screen',
        parameters=parameters, remappings=_remappings(ESTIMATOR_TOPICS))
    controller = Node(
        package='steer_controller', executable='controller', name='controller', output='screen',
        parameters=parameters, remappings=_remappings(CONTROLLER_TOPICS),
        condition=IfCondition(LaunchConfiguration('controller')))
    return LaunchDescription(arguments + [estimator, controller])
