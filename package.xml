<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>brain_motion_node</name>
  <version>0.1.0</version>
  <description>
    Online estimation of brain motion inside the skull from a skull-mounted IMU
    (instrumented mouthguard, headband, headform sensor): Kalman-filtered skull kinematics,
    the Laksari et al. (2015) constrained 1-DOF brain-skull model, BrIC / DAMAGE / HIC15 and
    an injury-risk flag, live over ROS 2 and offline over MCAP bags.
  </description>
  <maintainer email="dev@brain-motion.local">brain_motion developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>brain_motion_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>
  <!-- mcap, mcap-ros2-support, rosbags and filterpy have no rosdep key on every platform:
       pip install mcap mcap-ros2-support rosbags filterpy (README, "In a ROS 2 workspace") -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
