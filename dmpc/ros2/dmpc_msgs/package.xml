<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dmpc_msgs</name>
  <version>0.1.0</version>
  <description>
    Messages of dmpc's distributed model predictive control fleets: what agents exchange
    (AgentState: state, shared output, predicted plan) and what each agent records after a step
    (StepRecord). dmpc itself uses these types from pip without building this package; build it
    with colcon to echo, record or publish them from a ROS 2 installation.
  </description>
  <maintainer email="dmpc@example.org">dmpc maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
