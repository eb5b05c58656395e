"""The individualized human-like steering controller of the steer workspace.

``steer_controller.core`` -- the ROS-free controller (a driver profile turned
into steering torque, automated or shared, with its safety rules);
``steer_controller.profile`` -- profiles from files, messages and names, and
their stability check; ``steer_controller.controller_node`` -- the ROS 2 node
``controller``.
"""

from .core import ControllerOutput, ControllerSettings, DriverModel, HumanLikeController, MODES
from .profile import (Profile, ProfileError, check_assist, check_profile, load_profile,
                      profile_from_document, profile_from_message, profile_from_text,
                      shared_authority_limit)

__all__ = ['ControllerOutput', 'ControllerSettings', 'DriverModel', 'HumanLikeController',
           'MODES', 'Profile', 'ProfileError', 'check_assist', 'check_profile', 'load_profile',
           'profile_from_document', 'profile_from_message', 'profile_from_text',
           'shared_authority_limit']
