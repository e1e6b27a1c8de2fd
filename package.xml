<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>servo_ros</name>
  <version>0.1.0</version>
  <description>Simulated high-precision turntable servo loop (plant, controller, Lyapunov monitor,
    reference, MCAP recorder) as ROS 2 nodes, with the designs of its three source papers.</description>
  <maintainer email="servo-ros@example.invalid">servo_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- What the nodes, the servo-ros command and the launch file import at run time
       (tests/test_package_xml.py compares this list with the imports).  Keys as rosdep
       resolves them on Jazzy: ROS packages by name, Python libraries by their keys in
       ros/rosdistro rosdep/python.yaml. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>  <!-- `ros2 launch` of launch/servo_loop.launch.py -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python-control-pip</exec_depend>  <!-- LTI analysis (core/analysis, robust) -->
  <!-- mcap (the bag writer, servo_ros/bag) has no rosdep key (rosdep/python.yaml has only
       mcap-ros2-support): it is installed by pip from setup.py's install_requires. -->
  <!-- Optional at run time, so not exec_depend:
       matplotlib only for `servo-ros report` (pip extra "report"; key python3-matplotlib,
       a test_depend below because the report tests need it);
       zstandard and lz4 only to read bags with compressed chunks (servo_ros/bag/_mcap.py;
       no rosdep keys);
       foxglove-sdk only for the bridge node (pip extra "foxglove"; no rosdep key);
       websockets only for the bridge benchmark's client (a test_depend below). -->

  <!-- The tests (make test): imported by tests/ or run as tools. -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-matplotlib</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>
  <test_depend>mcap-ros2-support</test_depend>
  <test_depend>python3-mypy</test_depend>
  <test_depend>python3-ruff-pip</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>
  <test_depend>python3-websockets</test_depend>  <!-- the Foxglove client of the tests -->
  <test_depend>launch_testing</test_depend>
  <test_depend>launch_testing_ros</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
