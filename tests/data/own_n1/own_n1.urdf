<?xml version="1.0"?>
<!--
  own_n1: an independent acceptance arm for issue 26 (tests/test_own_n1.py), written from
  docs/scenario.md and docs/cables.md alone. Three revolute joints: j1 a yaw about +z (no
  gravity torque), then two pitch joints about +y (gravity on both); unequal links and a
  tool mass on a fixed joint (merged into link3 by the loader). Its sidecar
  own_n1.transmission.toml is a routing file: 4 open cables, n+1 routing.
    link1: column, m = 1.2 kg, L = 0.10 m, r = 0.04 m (solid cylinder along z)
    link2: rod,    m = 0.5 kg, L = 0.35 m, r = 0.015 m (along x, COM at L/2)
    link3: rod,    m = 0.3 kg, L = 0.20 m, r = 0.01 m  (along x, COM at L/2)
    tool:  m = 0.1 kg sphere r = 0.02 m at the end of link3
-->
<robot name="own_n1">
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <geometry><box size="0.1 0.1 0.3"/></geometry>
    </visual>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="40" velocity="8"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="1.2"/>
      <inertia ixx="1.48e-3" ixy="0" ixz="0" iyy="1.48e-3" iyz="0" izz="9.6e-4"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.1"/></geometry>
    </visual>
  </link>
  <joint name="j2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="40" velocity="8"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/><mass value="0.5"/>
      <inertia ixx="5.625e-5" ixy="0" ixz="0" iyy="5.1323e-3" iyz="0" izz="5.1323e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.175 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.015" length="0.35"/></geometry>
    </visual>
  </link>
  <joint name="j3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="2.2" effort="20" velocity="10"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/><mass value="0.3"/>
      <inertia ixx="1.5e-5" ixy="0" ixz="0" iyy="1.0075e-3" iyz="0" izz="1.0075e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.1 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.01" length="0.2"/></geometry>
    </visual>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/><child link="tool"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.1"/>
      <inertia ixx="1.6e-5" ixy="0" ixz="0" iyy="1.6e-5" iyz="0" izz="1.6e-5"/>
    </inertial>
    <visual>
      <geometry><sphere radius="0.02"/></geometry>
    </visual>
  </link>
</robot>
