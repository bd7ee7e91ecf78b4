<?xml version="1.0"?>
<!--
  AUBO-i5 with a two-finger stand-in gripper, for simulation (pybullet) and checks.

  Arm: the vendor's joint origins, axes (+z of each child), limits (the older +-175 deg versions,
  +-3.054 rad; the "360" versions allow +-2 pi, see kinematics.LIMITS_360) and link masses
  (/work/shared/AUBO-I5.md). Geometry: primitive cylinders sized from the vendor's collision
  cylinders; inertias are those of the same cylinders (diagonal, about the centre of mass).
  Frames: base_link is URDF base_link (the classic controller's base is 23.5 mm higher);
  wrist3_Link = the flange; tool0 = the flange (identity); tcp = the grasp frame of
  docs/conventions.md: midway between the fingertips, z = approach, x = closing direction.

  Gripper (kinematics.GripperModel holds the same numbers; tests check they agree): a palm box
  on the flange and two fingers on independent prismatic joints along the flange x axis (pybullet
  has no mimic joints), each 0 (closed, inner face on the centre line) to 0.06 m (open): opening
  up to 0.12 m; fingers 0.06 m long; pads with lateral friction 2.0. Bullet multiplies the two
  bodies' coefficients, so against an object of the default 0.5 the pair has mu = 1.0; two
  fingers squeezing with N newtons each hold up to 2 mu N = 2 N of weight, so a 300 g object
  (2.94 N) needs 1.5 N per finger; the 40 N joint effort leaves a wide margin (squeeze with
  15 N for a factor 10), and at 40 N still a factor 5 against an object of friction 0.1.
  The numbers follow kinematics.py (JOINTS, LIMITS, LINK_MASSES_KG, GRIPPER); the tests in
  tests/test_robot_kinematics.py check that they agree: edit both together.
-->
<robot name="aubo_i5">
  <material name="grey"><color rgba="0.75 0.75 0.78 1"/></material>
  <material name="dark"><color rgba="0.25 0.25 0.28 1"/></material>
  <material name="pad"><color rgba="0.85 0.35 0.2 1"/></material>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="1.539"/>
      <inertia ixx="3.1004e-03" ixy="0" ixz="0" iyy="3.1004e-03" iyz="0" izz="5.5596e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.05"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><cylinder radius="0.085" length="0.05"/></geometry>
    </collision>
  </link>
  <link name="shoulder_Link">
    <inertial>
      <origin xyz="0 0.0127604 -0.00698958" rpy="0 0 0"/>
      <mass value="4.849"/>
      <inertia ixx="1.0420e-02" ixy="0" ixz="0" iyy="9.9127e-03" iyz="0" izz="9.2351e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.011" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.122"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.035 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.06" length="0.07"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.011" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.122"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.035 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.06" length="0.07"/></geometry>
    </collision>
  </link>
  <link name="upperArm_Link">
    <inertial>
      <origin xyz="0.126706 0 0.01559" rpy="0 0 0"/>
      <mass value="10.836"/>
      <inertia ixx="1.7422e-02" ixy="0" ixz="0" iyy="2.1350e-01" iyz="0" izz="2.1028e-01"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.204 0 0.019" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.045" length="0.408"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.204 0 0.019" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.045" length="0.408"/></geometry>
    </collision>
  </link>
  <link name="foreArm_Link">
    <inertial>
      <origin xyz="0.0796036 0 0.066464" rpy="0 0 0"/>
      <mass value="2.849"/>
      <inertia ixx="1.0519e-02" ixy="0" ixz="0" iyy="4.8891e-02" iyz="0" izz="4.2176e-02"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0.188 0 0.1025" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.0375" length="0.376"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.04" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.2"/></geometry>
    </collision>
    <collision>
      <origin xyz="0.188 0 0.1025" rpy="0 1.57079632679 0"/>
      <geometry><cylinder radius="0.0375" length="0.376"/></geometry>
    </collision>
  </link>
  <link name="wrist1_Link">
    <inertial>
      <origin xyz="0 0.0075 -0.0375" rpy="0 0 0"/>
      <mass value="1.628"/>
      <inertia ixx="5.1408e-03" ixy="0" ixz="0" iyy="4.9150e-03" iyz="0" izz="1.5941e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.041" length="0.18"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 0.03 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.041" length="0.06"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.041" length="0.18"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 0.03 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.041" length="0.06"/></geometry>
    </collision>
  </link>
  <link name="wrist2_Link">
    <inertial>
      <origin xyz="0 -0.00975806 -0.0129032" rpy="0 0 0"/>
      <mass value="1.628"/>
      <inertia ixx="2.1360e-03" ixy="0" ixz="0" iyy="1.9513e-03" iyz="0" izz="1.5530e-03"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.041" length="0.1"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="0 -0.0275 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.041" length="0.055"/></geometry>
      <material name="grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.041" length="0.1"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.0275 0" rpy="1.57079632679 0 0"/>
      <geometry><cylinder radius="0.041" length="0.055"/></geometry>
    </collision>
  </link>
  <link name="wrist3_Link">
    <inertial>
      <origin xyz="0 0 -0.01975" rpy="0 0 0"/>
      <mass value="0.198"/>
      <inertia ixx="9.5354e-05" ixy="0" ixz="0" iyy="9.5354e-05" iyz="0" izz="1.3922e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 -0.01975" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0395"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 -0.01975" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0395"/></geometry>
    </collision>
  </link>
  <joint name="shoulder_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_Link"/>
    <origin xyz="0 0 0.122" rpy="0 0 3.14159265359"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="133" velocity="2.5964"/>
  </joint>
  <joint name="upperArm_joint" type="revolute">
    <parent link="shoulder_Link"/>
    <child link="upperArm_Link"/>
    <origin xyz="0 0.1215 0" rpy="-1.57079632679 -1.57079632679 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="133" velocity="2.5964"/>
  </joint>
  <joint name="foreArm_joint" type="revolute">
    <parent link="upperArm_Link"/>
    <child link="foreArm_Link"/>
    <origin xyz="0.408 0 0" rpy="-3.14159265359 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="133" velocity="2.5964"/>
  </joint>
  <joint name="wrist1_joint" type="revolute">
    <parent link="foreArm_Link"/>
    <child link="wrist1_Link"/>
    <origin xyz="0.376 0 0" rpy="3.14159265359 0 1.57079632679"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="13.5" velocity="3.1105"/>
  </joint>
  <joint name="wrist2_joint" type="revolute">
    <parent link="wrist1_Link"/>
    <child link="wrist2_Link"/>
    <origin xyz="0 0.1025 0" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="13.5" velocity="3.1105"/>
  </joint>
  <joint name="wrist3_joint" type="revolute">
    <parent link="wrist2_Link"/>
    <child link="wrist3_Link"/>
    <origin xyz="0 -0.094 0" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054" upper="3.054" effort="13.5" velocity="3.1105"/>
  </joint>
  <link name="tool0">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1.0000e-06" ixy="0" ixz="0" iyy="1.0000e-06" iyz="0" izz="1.0000e-06"/>
    </inertial>
  </link>
  <joint name="flange_tool0" type="fixed">
    <parent link="wrist3_Link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gripper_palm">
    <inertial>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <mass value="0.35"/>
      <inertia ixx="9.9167e-05" ixy="0" ixz="0" iyy="7.7292e-04" iyz="0" izz="8.1958e-04"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><box size="0.16 0.05 0.03"/></geometry>
      <material name="dark"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><box size="0.16 0.05 0.03"/></geometry>
    </collision>
  </link>
  <joint name="tool0_palm" type="fixed">
    <parent link="tool0"/>
    <child link="gripper_palm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="finger_left">
    <inertial>
      <origin xyz="0.006 0 0.03" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.6667e-05" ixy="0" ixz="0" iyy="1.5600e-05" iyz="0" izz="2.2667e-06"/>
    </inertial>
    <visual>
      <origin xyz="0.006 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.06"/></geometry>
      <material name="pad"/>
    </visual>
    <collision>
      <origin xyz="0.006 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.06"/></geometry>
    </collision>
    <contact>
      <lateral_friction value="2"/>
    </contact>
  </link>
  <joint name="finger_left_joint" type="prismatic">
    <parent link="gripper_palm"/>
    <child link="finger_left"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="0" upper="0.06" effort="40" velocity="0.1"/>
  </joint>
  <link name="finger_right">
    <inertial>
      <origin xyz="-0.006 0 0.03" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="1.6667e-05" ixy="0" ixz="0" iyy="1.5600e-05" iyz="0" izz="2.2667e-06"/>
    </inertial>
    <visual>
      <origin xyz="-0.006 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.06"/></geometry>
      <material name="pad"/>
    </visual>
    <collision>
      <origin xyz="-0.006 0 0.03" rpy="0 0 0"/>
      <geometry><box size="0.012 0.02 0.06"/></geometry>
    </collision>
    <contact>
      <lateral_friction value="2"/>
    </contact>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="gripper_palm"/>
    <child link="finger_right"/>
    <origin xyz="0 0 0.03" rpy="0 0 0"/>
    <axis xyz="-1 0 0"/>
    <limit lower="0" upper="0.06" effort="40" velocity="0.1"/>
  </joint>
  <link name="tcp">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.001"/>
      <inertia ixx="1.0000e-06" ixy="0" ixz="0" iyy="1.0000e-06" iyz="0" izz="1.0000e-06"/>
    </inertial>
  </link>
  <joint name="tool0_tcp" type="fixed">
    <parent link="tool0"/>
    <child link="tcp"/>
    <origin xyz="0 0 0.09" rpy="0 0 0"/>
  </joint>
</robot>
