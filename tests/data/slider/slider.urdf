<?xml version="1.0"?>
<!-- A revolute shoulder carrying a prismatic slide (issue 21: units = "deg" applies to
     revolute joints only; the slide's positions stay in metres). Small made-up numbers. -->
<robot name="slider">
  <link name="base"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="arm"/><origin xyz="0 0 0.2"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="50" velocity="5"/></joint>
  <link name="arm"><inertial><origin xyz="0.1 0 0"/><mass value="0.8"/><inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/></inertial></link>
  <joint name="slide" type="prismatic"><parent link="arm"/><child link="carriage"/><origin xyz="0.2 0 0"/><axis xyz="1 0 0"/><limit lower="-0.1" upper="0.3" effort="50" velocity="1"/></joint>
  <link name="carriage"><inertial><origin xyz="0.02 0 0"/><mass value="0.3"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial></link>
</robot>
