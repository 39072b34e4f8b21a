<?xml version="1.0"?>
<!--
  UR5 (CB series) written for veer from the public DH parameters
  (d1 0.089159, a2 -0.425, a3 -0.39225, d4 0.10915, d5 0.09465, d6 0.0823 m;
  alpha = [pi/2, 0, 0, pi/2, -pi/2, 0]).
  Every link frame below is the UR controller's DH frame i-1 turned by q_i about its z axis:
  joint i's origin is the DH transform Tz(d_{i-1}) Tx(a_{i-1}) Rx(alpha_{i-1}) and its axis is +z,
  so zero positions and positive directions are the UR controller's, "base" is the controller's
  base frame and "tool0" is the DH flange frame (at q = 0: x -0.81725, y -0.19145, z -0.005491).
  Geometry is primitive (cylinders); masses are UR's published link masses, inertias those of
  the main cylinder.
-->
<robot name="ur5">
  <material name="veer_grey"><color rgba="0.7 0.7 0.72 1"/></material>
  <link name="base"/>
  <joint name="base_fixed_joint" type="fixed">
    <parent link="base"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.00775833" ixy="0" ixz="0" iyy="0.00775833" iyz="0" izz="0.01125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.08"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.08"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.14"/>
  </joint>
  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 -0.067925 0.089159" rpy="1.5707963267948966 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.0235133" ixy="0" ixz="0" iyy="0.0235133" iyz="0" izz="0.00666"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.067925 0.089159" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.25585"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <visual>
      <origin xyz="0 0 0.0545795" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.069159"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 -0.067925 0.089159" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.25585"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0 0.0545795" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.069159"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.089159" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.14"/>
  </joint>
  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.132451" ixy="0" ixz="0" iyy="0.132451" iyz="0" izz="0.012237"/>
    </inertial>
    <visual>
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.054" length="0.425"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.425 0 0.076" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.1997"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.054" length="0.425"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.425 0 0.076" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.1997"/></geometry>
    </collision>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.14"/>
  </joint>
  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.0300793" ixy="0" ixz="0" iyy="0.0300793" iyz="0" izz="0.00182"/>
    </inertial>
    <visual>
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
    </collision>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.14"/>
  </joint>
  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0 0.06265" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.0026944" ixy="0" ixz="0" iyy="0.0026944" iyz="0" izz="0.00123424"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06265" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.143"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06265" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.143"/></geometry>
    </collision>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.14"/>
  </joint>
  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0.047325" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.00274261" ixy="0" ixz="0" iyy="0.00274261" iyz="0" izz="0.00123424"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.047325" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14465"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.047325" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.14465"/></geometry>
    </collision>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.14"/>
  </joint>
  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 0.04115" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="0.000201183" ixy="0" ixz="0" iyy="0.000201183" iyz="0" izz="0.000190249"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04115" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.0823"/></geometry>
      <material name="veer_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04115" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.0823"/></geometry>
    </collision>
  </link>
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
