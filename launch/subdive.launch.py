"""
Launch the planner, controller, plant and recorder with the installed parameter files.

For a full ROS 2 Jazzy install (``ros2 launch subdive_ros subdive.launch.py``); without
one, ``subdive mission`` starts the same nodes. The Fast DDS profile of the package
(0.25 s announcements) is set unless one is set already. The recorder writes its bag to
``bag_path`` (a launch argument; empty: ``subdive_<date>`` in the working directory).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = 'subdive_ros'
NODES = ('planner', 'controller', 'plant', 'recorder')
PARAMETER_FILE = 'subdive.yaml'
PROFILE_FILE = 'fastdds_discovery.xml'
PROFILE_VARIABLES = ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE')


def generate_launch_description():
    """Return the four nodes, each with ``config/subdive.yaml``, and the bag path argument."""
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')
    parameters = os.path.join(config, PARAMETER_FILE)
    actions = [DeclareLaunchArgument('bag_path', default_value='',
                                     description='bag directory of the recorder')]
    if not any(os.environ.get(variable) for variable in PROFILE_VARIABLES):
        actions.append(SetEnvironmentVariable(PROFILE_VARIABLES[0],
                                              os.path.join(config, PROFILE_FILE)))
    for name in NODES:
        node_parameters = [parameters]
        if name == 'recorder':
            node_parameters.append({'bag_path': LaunchConfiguration('bag_path')})
        actions.append(Node(package=PACKAGE, executable=name, name=name,
                            parameters=node_parameters, output='screen'))
    return LaunchDescription(actions)
