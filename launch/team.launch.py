"""Launch one brain_motion_node for a team: one sensor per athlete of a YAML list.

    ros2 launch brain_motion_node team.launch.py team_file:=config/team_example.yaml
    ros2 launch brain_motion_node team.launch.py team_file:=team.yaml params_file:=my_params.yaml

The team file (``brain_motion_node.ros.sensors.load_team``)::

    athletes:
      - name: a07                      # imu_topic defaults to /a07/head/imu
      - {name: a11, imu_topic: /mouthguards/a11/head/imu}

gives ``imu_topics: [/a07/head/imu, /mouthguards/a11/head/imu]``: athlete a07's outputs are
``/a07/brain/state``, ``/a07/brain/injury_risk`` (and ``/a07/brain/state_batch`` with
``state_batch``), its statuses on ``/diagnostics`` are named ``brain_motion /a07: ...``.
``state_batch`` (default true here) publishes every state of a burst in one message;
``publish_state`` (default false here) adds the per-sample topic. ``state_batch_depth``
(default 20 here, 100 in the node) is the batch topic's reliable queue: with 16 sensors the
node's memory stayed flat over 5 min at 20, and rose at 100 (docs/realtime.md); 20 batches
are about 20 ms of a subscriber's round trip at one burst per ms. ``lifecycle:=true``
starts the managed node (``brain_motion_lifecycle_node``, the same sensors) unconfigured,
as ``brain_motion.launch.py`` does. A params file given here must not set ``imu_topic``
(the old single-sensor name): the team's list is ``imu_topics``, and the node refuses both.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node


def _team_node(context):
    from brain_motion_node.ros.sensors import load_team

    team = load_team(LaunchConfiguration("team_file").perform(context))
    flag = {"true": True, "false": False}
    managed = flag[LaunchConfiguration("lifecycle").perform(context).lower()]
    kind, extra = (LifecycleNode, {"namespace": ""}) if managed else (Node, {})
    return [kind(
        package="brain_motion_node",
        executable="brain_motion_lifecycle_node" if managed else "brain_motion_node",
        name=LaunchConfiguration("node_name").perform(context),
        **extra,
        output="screen",
        parameters=[LaunchConfiguration("params_file").perform(context), {
            "imu_topics": [a["imu_topic"] for a in team],
            "state_batch": flag[LaunchConfiguration("state_batch").perform(context).lower()],
            "publish_state": flag[LaunchConfiguration("publish_state").perform(context).lower()],
            "state_batch_depth": int(LaunchConfiguration("state_batch_depth").perform(context)),
        }],
    )]


def generate_launch_description():
    share = get_package_share_directory("brain_motion_node")
    return LaunchDescription([
        DeclareLaunchArgument("team_file", description="YAML list of athletes (see the docstring)"),
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "brain_motion.yaml"),
                              description="ROS 2 params file for brain_motion_node"),
        DeclareLaunchArgument("node_name", default_value="brain_motion"),
        DeclareLaunchArgument("state_batch", default_value="true",
                              description="publish /<ns>/brain/state_batch (true/false)"),
        DeclareLaunchArgument("publish_state", default_value="false",
                              description="publish the per-sample /<ns>/brain/state (true/false)"),
        DeclareLaunchArgument("state_batch_depth", default_value="20",
                              description="reliable queue depth of each /<ns>/brain/state_batch"),
        DeclareLaunchArgument("lifecycle", default_value="false",
                              description="true: the managed (lifecycle) node, started "
                                          "unconfigured"),
        OpaqueFunction(function=_team_node),
    ])
