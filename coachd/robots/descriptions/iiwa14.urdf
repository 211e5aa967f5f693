<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820, described by coachd from published data:
     kinematics: axis offsets 0.36 / 0.42 / 0.40 / 0.126 m (base-A2, A2-A4, A4-A6, A6-flange),
     axis ranges and speeds and joint torques of the LBR iiwa 14 R820 specification;
     masses: approximate link masses as given in open iiwa 14 models (22.5 kg in all;
     the data sheet weighs ~30 kg with cabling and base flange);
     inertias approximate: diagonal, about an on-axis COM at mid-link.
     Collision and visual: one cylinder per link. All link frames are parallel to the base at q = 0. -->
<robot name="iiwa14">
  <link name="world"/>
  <joint name="world_joint" type="fixed"><parent link="world"/><child link="link0"/></joint>
  <link name="link0">
    <inertial><origin xyz="0 0 0.0788"/><mass value="5.0"/><inertia ixx="0.05" iyy="0.06" izz="0.03" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0788"/><geometry><cylinder radius="0.09" length="0.1375"/></geometry></visual>
    <collision><origin xyz="0 0 0.0788"/><geometry><cylinder radius="0.09" length="0.1375"/></geometry></collision>
  </link>
  <joint name="A1" type="revolute"><parent link="link0"/><child link="link1"/><origin xyz="0 0 0.1575"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" velocity="1.483530" effort="320"/></joint>
  <link name="link1">
    <inertial><origin xyz="0 0 0.1013"/><mass value="4.0"/><inertia ixx="0.1" iyy="0.09" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.1013"/><geometry><cylinder radius="0.075" length="0.1825"/></geometry></visual>
    <collision><origin xyz="0 0 0.1013"/><geometry><cylinder radius="0.075" length="0.1825"/></geometry></collision>
  </link>
  <joint name="A2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0 0 0.2025"/><axis xyz="0 1 0"/><limit lower="-2.094395" upper="2.094395" velocity="1.483530" effort="320"/></joint>
  <link name="link2">
    <inertial><origin xyz="0 0 0.1022"/><mass value="4.0"/><inertia ixx="0.05" iyy="0.018" izz="0.044" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.1022"/><geometry><cylinder radius="0.075" length="0.1845"/></geometry></visual>
    <collision><origin xyz="0 0 0.1022"/><geometry><cylinder radius="0.075" length="0.1845"/></geometry></collision>
  </link>
  <joint name="A3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0 0 0.2045"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" velocity="1.745329" effort="176"/></joint>
  <link name="link3">
    <inertial><origin xyz="0 0 0.1077"/><mass value="3.0"/><inertia ixx="0.08" iyy="0.075" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.1077"/><geometry><cylinder radius="0.07" length="0.1955"/></geometry></visual>
    <collision><origin xyz="0 0 0.1077"/><geometry><cylinder radius="0.07" length="0.1955"/></geometry></collision>
  </link>
  <joint name="A4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="0 0 0.2155"/><axis xyz="0 -1 0"/><limit lower="-2.094395" upper="2.094395" velocity="1.308997" effort="176"/></joint>
  <link name="link4">
    <inertial><origin xyz="0 0 0.0922"/><mass value="2.7"/><inertia ixx="0.03" iyy="0.01" izz="0.029" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0922"/><geometry><cylinder radius="0.07" length="0.1645"/></geometry></visual>
    <collision><origin xyz="0 0 0.0922"/><geometry><cylinder radius="0.07" length="0.1645"/></geometry></collision>
  </link>
  <joint name="A5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="0 0 0.1845"/><axis xyz="0 0 1"/><limit lower="-2.967060" upper="2.967060" velocity="2.268928" effort="110"/></joint>
  <link name="link5">
    <inertial><origin xyz="0 0 0.1077"/><mass value="1.7"/><inertia ixx="0.02" iyy="0.018" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.1077"/><geometry><cylinder radius="0.065" length="0.1955"/></geometry></visual>
    <collision><origin xyz="0 0 0.1077"/><geometry><cylinder radius="0.065" length="0.1955"/></geometry></collision>
  </link>
  <joint name="A6" type="revolute"><parent link="link5"/><child link="link6"/><origin xyz="0 0 0.2155"/><axis xyz="0 1 0"/><limit lower="-2.094395" upper="2.094395" velocity="2.356194" effort="40"/></joint>
  <link name="link6">
    <inertial><origin xyz="0 0 0.0405"/><mass value="1.8"/><inertia ixx="0.005" iyy="0.0036" izz="0.0047" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0405"/><geometry><cylinder radius="0.06" length="0.0610"/></geometry></visual>
    <collision><origin xyz="0 0 0.0405"/><geometry><cylinder radius="0.06" length="0.0610"/></geometry></collision>
  </link>
  <joint name="A7" type="revolute"><parent link="link6"/><child link="link7"/><origin xyz="0 0 0.081"/><axis xyz="0 0 1"/><limit lower="-3.054326" upper="3.054326" velocity="2.356194" effort="40"/></joint>
  <link name="link7">
    <inertial><origin xyz="0 0 0.0225"/><mass value="0.3"/><inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><origin xyz="0 0 0.0225"/><geometry><cylinder radius="0.045" length="0.0250"/></geometry></visual>
    <collision><origin xyz="0 0 0.0225"/><geometry><cylinder radius="0.045" length="0.0250"/></geometry></collision>
  </link>
  <link name="flange"/>
  <joint name="flange_joint" type="fixed"><parent link="link7"/><child link="flange"/><origin xyz="0 0 0.045"/></joint>
</robot>
