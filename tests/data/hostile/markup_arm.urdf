<?xml version="1.0"?>
<!-- Hostile names: markup, script, separators, mathtext, markdown (tests/test_names.py). -->

<!--
  cable_arm_2dof: the 2-DOF cable-driven arm of the paper's simulation (SPEC section 7).

  Two revolute joints about -y, so the arm moves in the vertical x-z plane and gravity
  (-z) acts on both joints. At q = 0 the arm is horizontal (largest gravity torque); a
  positive q lifts it.

  Link geometry and masses are a [choice] (the paper takes its rigid part from a reference we
  do not have): a light arm of two solid aluminium-like rods of radius r = 0.01 m.
    upper_link: m1 = 0.50 kg, L1 = 0.30 m, centre of mass at L1/2 on x.
    fore_link:  m2 = 0.30 kg, L2 = 0.25 m, centre of mass at L2/2 on x.
  Inertias about the centre of mass, thin solid rod along x (standard formulas):
    Ixx = m r^2 / 2,  Iyy = Izz = m (3 r^2 + L^2) / 12
    upper_link: Ixx = 2.5e-5, Iyy = Izz = 0.5 (3e-4 + 0.09) / 12 = 3.7625e-3  [kg m^2]
    fore_link:  Ixx = 1.5e-5, Iyy = Izz = 0.3 (3e-4 + 0.0625) / 12 = 1.57e-3   [kg m^2]
  Both are positive definite and satisfy the triangle inequality
  (Ixx + Iyy >= Izz, Iyy + Izz >= Ixx).
  The motor inertias (0.5 and 0.2 kg m^2, Table 1) dominate the link inertias, as in a
  cable-driven arm whose motors sit in the base.
  The tool link is a massless frame at the tip of the forearm (the end effector).
-->
<robot name='&lt;img src=x onerror="window.__pwned=1"&gt;'>
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.25" rpy="0 0 0"/>
      <geometry><box size="0.08 0.08 0.5"/></geometry>
      <material name="grey"><color rgba="0.5 0.5 0.55 1"/></material>
    </visual>
  </link>

  <joint name='&lt;iframe srcdoc="&lt;script&gt;parent.__pwned=1&lt;/script&gt;"&gt;&lt;/iframe&gt;' type="revolute">
    <parent link="base_link"/>
    <child link="&lt;script&gt;window.__pwned=1&lt;/script&gt;"/>
    <origin xyz="0 0 0.5" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="50" velocity="10"/>
  </joint>

  <link name="&lt;script&gt;window.__pwned=1&lt;/script&gt;">
    <inertial>
      <origin xyz="0.15 0 0" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="2.5e-5" ixy="0" ixz="0" iyy="3.7625e-3" iyz="0" izz="3.7625e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.15 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.02" length="0.3"/></geometry>
      <material name="blue"><color rgba="0.2 0.4 0.8 1"/></material>
    </visual>
  </link>

  <joint name="x/../../../ESCAPED | $\frac{a}{b}$ **b** [l](javascript:parent.__pwned=1) `c`" type="revolute">
    <parent link="&lt;script&gt;window.__pwned=1&lt;/script&gt;"/>
    <child link="# heading | a|b"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-3.14159" upper="3.14159" effort="50" velocity="10"/>
  </joint>

  <link name="# heading | a|b">
    <inertial>
      <origin xyz="0.125 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="1.5e-5" ixy="0" ixz="0" iyy="1.57e-3" iyz="0" izz="1.57e-3"/>
    </inertial>
    <visual>
      <origin xyz="0.125 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.015" length="0.25"/></geometry>
      <material name="orange"><color rgba="0.9 0.5 0.1 1"/></material>
    </visual>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="# heading | a|b"/>
    <child link="tool"/>
    <origin xyz="0.25 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tool">
    <visual>
      <geometry><sphere radius="0.02"/></geometry>
      <material name="red"><color rgba="0.8 0.1 0.1 1"/></material>
    </visual>
  </link>
</robot>
