<?xml version="1.0"?>
<!--
  KUKA LBR iiwa 14 R820 written for veer from the public kinematic parameters:
  base to shoulder (A2) 0.36 m, shoulder to elbow (A4) 0.42 m, elbow to wrist (A6) 0.40 m,
  wrist to flange 0.126 m. Zero is the arm straight up (flange at z = 1.306 m, flange z up);
  joint axes in the zero pose are z, y, z, -y, z, y, z, as on the KUKA controller.
  Limits: +-170, +-120, +-170, +-120, +-170, +-120, +-175 deg; 85, 85, 100, 75, 130, 135, 135 deg/s.
  Geometry is primitive (cylinders); masses are plausible, inertias those of the cylinders.
-->
<robot name="iiwa14">
  <material name="veer_grey"><color rgba="0.9 0.45 0.1 1"/></material>
  <link name="iiwa_link_0">
    <inertial>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <mass value="5"/>
      <inertia ixx="0.0183359" ixy="0" ixz="0" iyy="0.0183359" iyz="0" izz="0.016"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.1575"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.07875" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.1575"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/>
    <child link="iiwa_link_1"/>
    <origin xyz="0 0 0.1575" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="320" velocity="1.4835298641951802"/>
  </joint>
  <link name="iiwa_link_1">
    <inertial>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0185688" ixy="0" ixz="0" iyy="0.0185688" iyz="0" izz="0.0098"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2025"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.10125" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2025"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/>
    <child link="iiwa_link_2"/>
    <origin xyz="0 0 0.2025" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="320" velocity="1.4835298641951802"/>
  </joint>
  <link name="iiwa_link_2">
    <inertial>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.0188401" ixy="0" ixz="0" iyy="0.0188401" iyz="0" izz="0.0098"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2045"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.10225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.07" length="0.2045"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/>
    <child link="iiwa_link_3"/>
    <origin xyz="0 0 0.2045" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="176" velocity="1.7453292519943295"/>
  </joint>
  <link name="iiwa_link_3">
    <inertial>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <mass value="3"/>
      <inertia ixx="0.0147788" ixy="0" ixz="0" iyy="0.0147788" iyz="0" izz="0.0063375"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.2155"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.2155"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/>
    <child link="iiwa_link_4"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="176" velocity="1.3089969389957472"/>
  </joint>
  <link name="iiwa_link_4">
    <inertial>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <mass value="2.7"/>
      <inertia ixx="0.0105109" ixy="0" ixz="0" iyy="0.0105109" iyz="0" izz="0.00570375"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.1845"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.1845"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/>
    <child link="iiwa_link_5"/>
    <origin xyz="0 0 0.1845" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="110" velocity="2.2689280275926285"/>
  </joint>
  <link name="iiwa_link_5">
    <inertial>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <mass value="1.7"/>
      <inertia ixx="0.00810904" ixy="0" ixz="0" iyy="0.00810904" iyz="0" izz="0.00306"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2155"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.10775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2155"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/>
    <child link="iiwa_link_6"/>
    <origin xyz="0 0 0.2155" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="40" velocity="2.356194490192345"/>
  </joint>
  <link name="iiwa_link_6">
    <inertial>
      <origin xyz="0 0 0.0405" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.00260415" ixy="0" ixz="0" iyy="0.00260415" iyz="0" izz="0.00324"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0405" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.081"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0405" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.081"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/>
    <child link="iiwa_link_7"/>
    <origin xyz="0 0 0.081" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0543261909900767" upper="3.0543261909900767" effort="40" velocity="2.356194490192345"/>
  </joint>
  <link name="iiwa_link_7">
    <inertial>
      <origin xyz="0 0 0.0225" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.000238125" ixy="0" ixz="0" iyy="0.000238125" iyz="0" izz="0.000375"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.045"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0225" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.045"/></geometry>
    </collision>
  </link>
  <joint name="iiwa_joint_ee" type="fixed">
    <parent link="iiwa_link_7"/>
    <child link="iiwa_link_ee"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_link_ee"/>
</robot>
