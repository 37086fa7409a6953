<?xml version="1.0"?>
<!--
  cable_arm_3dof_n1: a 3-joint planar arm driven by n+1 = 4 open cables (issue 26), made for
  cdm_arm's routed-cable tests and benchmarks. Its sidecar cable_arm_3dof_n1.transmission.toml
  is a routing file (cables, motors, routing matrix), so load_arm("urdf/cable_arm_3dof_n1.urdf")
  gives an arm whose `routing` is that file.

  Three revolute joints about -y (motion in the vertical x-z plane, gravity on every joint);
  at q = 0 the arm is horizontal. Links are thin solid rods of radius 0.01 m:
    link1: m = 0.6 kg, L = 0.30 m;  link2: m = 0.4 kg, L = 0.25 m;  link3: m = 0.2 kg, L = 0.15 m
  centre of mass at L/2; Ixx = m r^2 / 2, Iyy = Izz = m (3 r^2 + L^2) / 12.
-->
<robot name="cable_arm_3dof_n1">
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.5"/></geometry>
    </visual>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="50" velocity="10"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/><mass value="0.6"/>
      <inertia ixx="3.0e-5" ixy="0" ixz="0" iyy="4.515e-3" iyz="0" izz="4.515e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.02" length="0.3"/></geometry>
    </visual>
  </link>
  <joint name="j2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="50" velocity="10"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.125 0 0" rpy="0 0 0"/><mass value="0.4"/>
      <inertia ixx="2.0e-5" ixy="0" ixz="0" iyy="2.0933e-3" iyz="0" izz="2.0933e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.015" length="0.25"/></geometry>
    </visual>
  </link>
  <joint name="j3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="50" velocity="10"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.075 0 0" rpy="0 0 0"/><mass value="0.2"/>
      <inertia ixx="1.0e-5" ixy="0" ixz="0" iyy="3.8e-4" iyz="0" izz="3.8e-4"/>
    </inertial>
    <visual>
      <origin xyz="0.075 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.012" length="0.15"/></geometry>
    </visual>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/><child link="tool"/>
    <origin xyz="0.15 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
