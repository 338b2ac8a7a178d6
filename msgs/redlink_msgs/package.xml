<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>redlink_msgs</name>
  <version>0.1.0</version>
  <description>Messages and services of the redlink stack (redundant planar link mechanisms): Cartesian targets, redundancy-resolver state, controller state, joint-failure service, the FollowCartesianPath action. Every field is commented with its unit.</description>
  <maintainer email="redlink@example.com">redlink</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>action_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
