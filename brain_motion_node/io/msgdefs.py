"""ros2msg schema texts (rosbag2 / mcap-ros2 concatenated form) of the contract types.

Written into every MCAP we produce so that Foxglove, ``ros2 bag``, mcap-ros2-support and
rosbags can decode the bags without the message packages. The project messages are read
from ``msgdefs/*.msg`` (copies of ``msg_defs/msg``, checked equal by tests/test_bags.py).
"""

import functools
from importlib import resources

SEPARATOR = "=" * 80 + "\n"

STANDARD = {
    'sensor_msgs/msg/Imu': 'std_msgs/Header header\ngeometry_msgs/Quaternion orientation\nfloat64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\nfloat64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\nfloat64[9] linear_acceleration_covariance\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n================================================================================\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n================================================================================\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n',
    'geometry_msgs/msg/Vector3Stamped': 'std_msgs/Header header\nVector3 vector\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n================================================================================\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n',
    'diagnostic_msgs/msg/DiagnosticArray': 'std_msgs/Header header\nDiagnosticStatus[] status\n================================================================================\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n================================================================================\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n================================================================================\nMSG: diagnostic_msgs/DiagnosticStatus\nbyte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n================================================================================\nMSG: diagnostic_msgs/KeyValue\nstring key\nstring value\n',
}


_HEADER_DEPS = SEPARATOR + "MSG: std_msgs/Header\n" + 'builtin_interfaces/Time stamp\nstring frame_id\n' + SEPARATOR + "MSG: builtin_interfaces/Time\n" + 'int32 sec\nuint32 nanosec\n'


@functools.lru_cache(maxsize=None)  # read once: every output bag carries these schemas
def _project(name: str) -> str:
    text = resources.files("brain_motion_node").joinpath("msgdefs", name + ".msg").read_text()
    return text if text.endswith("\n") else text + "\n"


def schema_text(type_name: str) -> str:
    """The ros2msg schema text of ``type_name`` (e.g. ``sensor_msgs/msg/Imu``)."""
    if type_name in STANDARD:
        return STANDARD[type_name]
    pkg, _, name = type_name.split("/")
    if pkg != "brain_motion_msgs":
        raise KeyError(type_name)
    if name == "BrainStateBatch":  # BrainState[] inside: its definition follows
        return (_project(name) + _HEADER_DEPS + SEPARATOR + "MSG: brain_motion_msgs/BrainState\n"
                + _project("BrainState"))
    return _project(name) + _HEADER_DEPS
