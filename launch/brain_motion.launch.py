"""Launch brain_motion_node with the shipped parameters.

    ros2 launch brain_motion_node brain_motion.launch.py
    ros2 launch brain_motion_node brain_motion.launch.py params_file:=/path/to/params.yaml imu_topic:=/mouthguard/imu
    ros2 launch brain_motion_node brain_motion.launch.py lifecycle:=true

``lifecycle:=true`` starts the managed node (``brain_motion_lifecycle_node``) instead: it
comes up unconfigured and processes samples only once configured and activated
(``ros2 lifecycle set /brain_motion configure``, then ``activate``, or a lifecycle
manager).
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory("brain_motion_node"), "config",
                                  "brain_motion.yaml")
    params_file = LaunchConfiguration("params_file")
    imu_topic = LaunchConfiguration("imu_topic")
    lifecycle = LaunchConfiguration("lifecycle")
    common = dict(package="brain_motion_node", name="brain_motion", output="screen",
                  parameters=[params_file], remappings=[("/head/imu", imu_topic)])
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS 2 params file for brain_motion_node"),
        DeclareLaunchArgument("imu_topic", default_value="/head/imu",
                              description="sensor_msgs/Imu topic of the skull-mounted IMU"),
        DeclareLaunchArgument("lifecycle", default_value="false",
                              description="true: the managed (lifecycle) node, started "
                                          "unconfigured"),
        Node(executable="brain_motion_node", condition=UnlessCondition(lifecycle), **common),
        LifecycleNode(executable="brain_motion_lifecycle_node", namespace="",
                      condition=IfCondition(lifecycle), **common),
    ])
