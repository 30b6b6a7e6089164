<?xml version="1.0" encoding="utf-8"?>
<!--
  ur5_leap_right: UR5 (CB3) arm with a right 16-DoF LEAP Hand on its tool flange.
  This file is the CordViP serving stack's own robot description (see README.md next to it).

  Where the numbers come from
  * Arm kinematics: UR's published standard-DH table for the UR5 (CB3):
      d1 = 0.089159, a2 = -0.425, a3 = -0.39225, d4 = 0.10915, d5 = 0.09465, d6 = 0.0823,
      a1 = a4 = a5 = a6 = 0, d2 = d3 = 0, alpha = [pi/2, 0, 0, pi/2, -pi/2, 0].
    With T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), joint i of this file sits in DH frame i-1:
    joint 1 has the identity origin; joint i+1 has origin xyz = (a_i, 0, d_i), rpy = (alpha_i, 0, 0);
    every axis is z. The fixed joint to `flange` carries (a_6, 0, d_6), (alpha_6, 0, 0), so the
    pose of `flange` in `base` is exactly the closed-form DH flange pose (the UR controller's
    tool flange with zero TCP offset).
  * Arm limits (UR's ROS 2 description, citing the UR manuals): +-2 pi on every joint, elbow trimmed
    to +-pi; 180 deg/s = pi rad/s; 150 N m (shoulder_pan, shoulder_lift, elbow), 28 N m (wrists).
  * Arm masses: UR's published UR5 (CB3) link masses. Arm link shapes are project-made primitives
    (cylinders) sized to the real UR5 (link radii 0.0315-0.075 m, upper arm 0.425 m, forearm 0.392 m).
    Inertia tensors and centres of mass assume uniform density over those primitives.
  * Hand kinematics (joint origins, axes, limits, effort/velocity, parent/child structure, fingertip
    frames) and hand link masses: the right LEAP Hand URDF of the dex-urdf collection (MIT licence;
    LEAP Hand kinematics by the LEAP Hand authors, MIT). Numbers are carried over verbatim, including the
    source's truncated constants 1.57079 (pi/2) and 3.14159 (pi), so joint frames match it digit for digit.
    Joint "k" of that file (k = motor ID) is `leap_k` here; its `palm_lower` link is `palm` here.
  * Hand link shapes: project-made boxes and cylinders, fitted in each link frame to the extent of
    that link's dex-urdf visual mesh (visual origin applied; the meshes themselves are not used or shipped).
  * Mount (how the CordViP authors put the hand on the arm, in their ROS-convention URDF):
      ROS ur_description: wrist_3_link -> ee_link  xyz (0, 0.0823, 0) rpy (0, 0, pi/2)
                          wrist_3_link -> tool0    xyz (0, 0.0823, 0) rpy (-pi/2, 0, 0)
      CordViP:            ee_link -> palm_lower    xyz (0, 0.03, 0.06) rpy (pi, -pi/2, pi)
    Here `flange` = DH frame 6 = ROS tool0, so flange_from_ee_link = inverse(wrist3_from_tool0) *
    wrist3_from_ee_link = Rx(pi/2) * Rz(pi/2) with zero translation (both origins coincide), which as
    URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll)) is (pi/2, -pi/2, 0).
  Angles are radians, lengths metres. Hand angles are in URDF convention (0 = straight finger; the
  Dynamixel motors read URDF angle + pi).
-->
<robot name="ur5_leap_right">

  <!-- ================= UR5 (CB3) arm, one link per DH frame ================= -->

  <link name="base">
    <!-- DH frame 0: z = shoulder_pan axis, origin on the mounting face. ROS base_link is this frame turned by pi about z. -->
    <visual name="base_mount">
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.04"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="base_mount">
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.04"/></geometry>
    </collision>
  </link>

  <!-- joint 1 in DH frame 0; origin = identity: joint 1 axis is DH z0 -->
  <joint name="shoulder_pan" type="revolute">
    <parent link="base"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.141592653589793"/>
  </joint>
  <link name="shoulder_link">
    <!-- DH frame 0 turned by shoulder_pan; shoulder_lift axis is -y at z = d1 -->
    <visual name="shoulder_body">
      <origin xyz="0 0 0.064579" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.04916"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="shoulder_body">
      <origin xyz="0 0 0.064579" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.04916"/></geometry>
    </collision>
    <visual name="shoulder_lift_housing">
      <origin xyz="0 -0.0075 0.089159" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.135"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="shoulder_lift_housing">
      <origin xyz="0 -0.0075 0.089159" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.135"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 -0.005498 0.082598" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="8.1264e-03" ixy="0" ixz="0" iyy="6.4074e-03" iyz="1.3347e-04" izz="8.3790e-03"/>
    </inertial>
  </link>

  <!-- joint 2 in DH frame 1; origin = DH row 1: a1 = 0, d1 = 0.089159, alpha1 = 1.5707963267948966 -->
  <joint name="shoulder_lift" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.089159" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.141592653589793"/>
  </joint>
  <link name="upper_arm_link">
    <!-- DH frame 1 turned by shoulder_lift; z = shoulder_lift axis, elbow at x = a2. The tube sits 0.13585 m along +z (UR5 shoulder offset; d4 = 0.13585 - 0.1197 + 0.093) -->
    <visual name="shoulder_end_housing">
      <origin xyz="0 0 0.1355" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.121"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="shoulder_end_housing">
      <origin xyz="0 0 0.1355" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.121"/></geometry>
    </collision>
    <visual name="upper_arm_tube">
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="0.425"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="upper_arm_tube">
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.05" length="0.425"/></geometry>
    </collision>
    <visual name="elbow_housing">
      <origin xyz="-0.425 0 0.1335" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.125"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="elbow_housing">
      <origin xyz="-0.425 0 0.1335" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.125"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.20599 0 0.135295" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="1.3561e-02" ixy="0" ixz="-7.3007e-04" iyy="2.4615e-01" iyz="0" izz="2.4459e-01"/>
    </inertial>
  </link>

  <!-- joint 3 in DH frame 2; origin = DH row 2: a2 = -0.425, d2 = 0, alpha2 = 0 -->
  <joint name="elbow" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150" velocity="3.141592653589793"/>
  </joint>
  <link name="forearm_link">
    <!-- DH frame 2 turned by elbow; z = elbow axis, wrist_1 at x = a3. The tube sits 0.01615 m along +z (0.13585 - 0.1197) -->
    <visual name="elbow_end_housing">
      <origin xyz="0 0 0.0185" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.105"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="elbow_end_housing">
      <origin xyz="0 0 0.0185" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.105"/></geometry>
    </collision>
    <visual name="forearm_tube">
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="forearm_tube">
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
    </collision>
    <visual name="wrist_1_housing">
      <origin xyz="-0.39225 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
      <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
    </visual>
    <collision name="wrist_1_housing">
      <origin xyz="-0.39225 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.181448 0 0.01653" rpy="0 0 0"/>
      <mass value="2.33"/>
      <inertia ixx="2.4425e-03" ixy="0" ixz="-3.3920e-04" iyy="5.6050e-02" iyz="0" izz="5.5812e-02"/>
    </inertial>
  </link>

  <!-- joint 4 in DH frame 3; origin = DH row 3: a3 = -0.39225, d3 = 0, alpha3 = 0 -->
  <joint name="wrist_1" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
  </joint>
  <link name="wrist_1_link">
    <!-- DH frame 3 turned by wrist_1; wrist_2 axis is -y at z = d4 -->
    <visual name="wrist_1_body">
      <origin xyz="0 0 0.084575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.04915"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="wrist_1_body">
      <origin xyz="0 0 0.084575" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.04915"/></geometry>
    </collision>
    <visual name="wrist_2_housing">
      <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="wrist_2_housing">
      <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.10047" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="1.4042e-03" ixy="0" ixz="0" iyy="1.2711e-03" iyz="0" izz="1.3673e-03"/>
    </inertial>
  </link>

  <!-- joint 5 in DH frame 4; origin = DH row 4: a4 = 0, d4 = 0.10915, alpha4 = 1.5707963267948966 -->
  <joint name="wrist_2" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
  </joint>
  <link name="wrist_2_link">
    <!-- DH frame 4 turned by wrist_2; wrist_3 axis is +y at z = d5 -->
    <visual name="wrist_2_body">
      <origin xyz="0 0 0.069825" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.04965"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="wrist_2_body">
      <origin xyz="0 0 0.069825" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.04965"/></geometry>
    </collision>
    <visual name="wrist_3_housing">
      <origin xyz="0 0 0.09465" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="wrist_3_housing">
      <origin xyz="0 0 0.09465" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.085824" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="1.4086e-03" ixy="0" ixz="0" iyy="1.2760e-03" iyz="0" izz="1.3668e-03"/>
    </inertial>
  </link>

  <!-- joint 6 in DH frame 5; origin = DH row 5: a5 = 0, d5 = 0.09465, alpha5 = -1.5707963267948966 -->
  <joint name="wrist_3" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
  </joint>
  <link name="wrist_3_link">
    <!-- DH frame 5 turned by wrist_3; the tool flange face is at z = d6 -->
    <visual name="wrist_3_body">
      <origin xyz="0 0 0.05865" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0273"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="wrist_3_body">
      <origin xyz="0 0 0.05865" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0273"/></geometry>
    </collision>
    <visual name="tool_flange">
      <origin xyz="0 0 0.0773" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0315" length="0.01"/></geometry>
      <material name="ur_blue"><color rgba="0.35 0.55 0.75 1"/></material>
    </visual>
    <collision name="tool_flange">
      <origin xyz="0 0 0.0773" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0315" length="0.01"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.06248" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="8.2325e-05" ixy="0" ixz="0" iyy="8.2325e-05" iyz="0" izz="1.2413e-04"/>
    </inertial>
  </link>

  <!-- DH row 6: a6 = 0, d6 = 0.0823, alpha6 = 0. flange = DH frame 6 = the tool flange face (ROS tool0). -->
  <joint name="flange_fixed" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="flange"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>
  </joint>
  <link name="flange"/>

  <!-- ================= mount: flange -> ee_link -> palm (CordViP authors' mount) ================= -->

  <!-- ee_link = ROS ur_description ee_link (x out of the flange). flange_from_ee_link = Rx(pi/2) Rz(pi/2)
       = [[0,-1,0],[0,0,-1],[1,0,0]], written as rpy (pi/2, -pi/2, 0); no translation. -->
  <joint name="ee_fixed" type="fixed">
    <parent link="flange"/>
    <child link="ee_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 -1.5707963267948966 0"/>
  </joint>
  <link name="ee_link"/>

  <!-- CordViP mount_joint: ee_link -> palm_lower at xyz (0, 0.03, 0.06), rpy (pi, -pi/2, pi) (= Ry(-pi/2)).
       Composed: palm in flange = rotation [[0,-1,0],[-1,0,0],[0,0,-1]], translation (-0.03, -0.06, 0).
       The palm's back plate reaches 11.3 mm behind the flange face (the authors' numbers, no adapter). -->
  <joint name="mount" type="fixed">
    <parent link="ee_link"/>
    <child link="palm"/>
    <origin xyz="0 0.03 0.06" rpy="3.141592653589793 -1.5707963267948966 3.141592653589793"/>
  </joint>

  <!-- ================= right LEAP Hand (kinematics from dex-urdf leap_hand_right.urdf, MIT) ================= -->
  <!-- Link shapes: boxes/cylinders fitted to the extent of each dex-urdf visual mesh in the link frame. -->

  <link name="palm">
    <!-- hand root (dex-urdf "palm_lower"); fitted to dex-urdf visual mesh of "palm_lower": extent x [-100.0, 3.0] y [-98.7, 25.8] z [-34.7, 11.3] mm; mass from dex-urdf -->
    <visual name="palm_thumb_bay_cover">
      <origin xyz="-0.087 -0.03025 0.00915" rpy="0 0 0"/>
      <geometry><box size="0.026 0.1111 0.0043"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="palm_thumb_bay_cover">
      <origin xyz="-0.087 -0.03025 0.00915" rpy="0 0 0"/>
      <geometry><box size="0.026 0.1111 0.0043"/></geometry>
    </collision>
    <visual name="palm_thumb_side">
      <origin xyz="-0.087 -0.05645 -0.01385" rpy="0 0 0"/>
      <geometry><box size="0.026 0.0729 0.0417"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="palm_thumb_side">
      <origin xyz="-0.087 -0.05645 -0.01385" rpy="0 0 0"/>
      <geometry><box size="0.026 0.0729 0.0417"/></geometry>
    </collision>
    <visual name="palm_end_wall">
      <origin xyz="-0.0985 -0.0055 -0.0079" rpy="0 0 0"/>
      <geometry><box size="0.003 0.029 0.0298"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="palm_end_wall">
      <origin xyz="-0.0985 -0.0055 -0.0079" rpy="0 0 0"/>
      <geometry><box size="0.003 0.029 0.0298"/></geometry>
    </collision>
    <visual name="palm_body">
      <origin xyz="-0.052 -0.0365 -0.0117" rpy="0 0 0"/>
      <geometry><box size="0.044 0.1246 0.046"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="palm_body">
      <origin xyz="-0.052 -0.0365 -0.0117" rpy="0 0 0"/>
      <geometry><box size="0.044 0.1246 0.046"/></geometry>
    </collision>
    <visual name="palm_body_front">
      <origin xyz="-0.0225 -0.03635 -0.00875" rpy="0 0 0"/>
      <geometry><box size="0.015 0.1243 0.0401"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="palm_body_front">
      <origin xyz="-0.0225 -0.03635 -0.00875" rpy="0 0 0"/>
      <geometry><box size="0.015 0.1243 0.0401"/></geometry>
    </collision>
    <visual name="palm_finger_mounts">
      <origin xyz="-0.006 -0.03575 -0.0112" rpy="0 0 0"/>
      <geometry><box size="0.018 0.1193 0.034"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="palm_finger_mounts">
      <origin xyz="-0.006 -0.03575 -0.0112" rpy="0 0 0"/>
      <geometry><box size="0.018 0.1193 0.034"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.047461 -0.039238 -0.010979" rpy="0 0 0"/>
      <mass value="0.237"/>
      <inertia ixx="3.2011e-04" ixy="-2.7693e-05" ixz="-1.4369e-06" iyy="2.1859e-04" iyz="-3.0460e-06" izz="4.6252e-04"/>
    </inertial>
  </link>

  <!-- index: motors 1, 0, 2, 3. Chain order palm -> leap_1 -> leap_0 -> leap_2 -> leap_3 (as in dex-urdf). -->
  <!-- leap_1 = dex-urdf joint "1" (index forward (MCP flexion)) -->
  <joint name="leap_1" type="revolute">
    <parent link="palm"/>
    <child link="mcp_joint"/>
    <origin xyz="-0.0070 0.0230 -0.0187" rpy="1.57079 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.314" upper="2.23" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="mcp_joint">
    <!-- fitted to dex-urdf visual mesh of "mcp_joint": extent x [-43.0, 10.0] y [-8.0, 62.5] z [-2.8, 33.0] mm; mass from dex-urdf -->
    <visual name="mcp_joint_box0">
      <origin xyz="-0.02605 0.0355 0.02885" rpy="0 0 0"/>
      <geometry><box size="0.0251 0.0242 0.0083"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_box0">
      <origin xyz="-0.02605 0.0355 0.02885" rpy="0 0 0"/>
      <geometry><box size="0.0251 0.0242 0.0083"/></geometry>
    </collision>
    <visual name="mcp_joint_box1">
      <origin xyz="-0.02715 0.03975 0.0146" rpy="0 0 0"/>
      <geometry><box size="0.0319 0.0457 0.0204"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_box1">
      <origin xyz="-0.02715 0.03975 0.0146" rpy="0 0 0"/>
      <geometry><box size="0.0319 0.0457 0.0204"/></geometry>
    </collision>
    <visual name="mcp_joint_box2">
      <origin xyz="-0.00065 0.00645 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0213 0.0291 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_box2">
      <origin xyz="-0.00065 0.00645 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0213 0.0291 0.0347"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.016926 0.026645 0.015819" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="1.9834e-05" ixy="8.9592e-06" ixz="5.5343e-07" iyy="1.3277e-05" iyz="-5.4818e-07" izz="2.6608e-05"/>
    </inertial>
  </link>
  <!-- leap_0 = dex-urdf joint "0" (index side (MCP abduction)) -->
  <joint name="leap_0" type="revolute">
    <parent link="mcp_joint"/>
    <child link="pip"/>
    <origin xyz="-0.0122 0.03810 0.01450" rpy="-1.57079 0 1.57079"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="pip">
    <!-- fitted to dex-urdf visual mesh of "pip": extent x [-9.5, 24.5] y [-14.6, 15.0] z [-23.1, -0.1] mm; mass from dex-urdf -->
    <visual name="pip_box0">
      <origin xyz="0.00745 0.0002 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="pip_box0">
      <origin xyz="0.00745 0.0002 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.00745 0.0002 -0.01155" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.7594e-06" ixy="0" ixz="0" iyy="4.5238e-06" iyz="0" izz="5.4373e-06"/>
    </inertial>
  </link>
  <!-- leap_2 = dex-urdf joint "2" (index PIP) -->
  <joint name="leap_2" type="revolute">
    <parent link="pip"/>
    <child link="dip"/>
    <origin xyz="0.015 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.506" upper="1.885" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="dip">
    <!-- fitted to dex-urdf visual mesh of "dip": extent x [-10.0, 24.5] y [-46.1, 8.0] z [-2.9, 31.7] mm; mass from dex-urdf -->
    <visual name="dip_box0">
      <origin xyz="-0.00005 -0.00745 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0309 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="dip_box0">
      <origin xyz="-0.00005 -0.00745 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0309 0.0347"/></geometry>
    </collision>
    <visual name="dip_box1">
      <origin xyz="0.00745 -0.03445 0.0141" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0233 0.0296"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="dip_box1">
      <origin xyz="0.00745 -0.03445 0.0141" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0233 0.0296"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.003864 -0.021539 0.014267" rpy="0 0 0"/>
      <mass value="0.037"/>
      <inertia ixx="1.2198e-05" ixy="1.8696e-06" ixz="2.4235e-08" iyy="6.1720e-06" iyz="-8.7246e-08" izz="1.1998e-05"/>
    </inertial>
  </link>
  <!-- leap_3 = dex-urdf joint "3" (index DIP) -->
  <joint name="leap_3" type="revolute">
    <parent link="dip"/>
    <child link="fingertip"/>
    <origin xyz="0 -0.0361 0.0002" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.366" upper="2.042" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="fingertip">
    <!-- fitted to dex-urdf visual mesh of "fingertip": extent x [-11.2, 9.9] y [-49.5, 8.0] z [-2.9, 31.7] mm; mass from dex-urdf -->
    <visual name="fingertip_pad">
      <origin xyz="-0.00085 -0.0294 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0196 0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_pad">
      <origin xyz="-0.00085 -0.0294 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0196 0.0241"/></geometry>
    </collision>
    <visual name="fingertip_tip_flat_side">
      <origin xyz="-0.006 -0.0443 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_tip_flat_side">
      <origin xyz="-0.006 -0.0443 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0241"/></geometry>
    </collision>
    <visual name="fingertip_round_tip">
      <origin xyz="-0.00085 -0.03915 0.01445" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_round_tip">
      <origin xyz="-0.00085 -0.03915 0.01445" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0241"/></geometry>
    </collision>
    <visual name="fingertip_box0">
      <origin xyz="-0.00005 -0.00585 0.0144" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0277 0.0348"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_box0">
      <origin xyz="-0.00005 -0.00585 0.0144" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0277 0.0348"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.000798 -0.020913 0.014426" rpy="0 0 0"/>
      <mass value="0.016"/>
      <inertia ixx="5.6036e-06" ixy="-2.1969e-07" ixz="2.9077e-10" iyy="1.7139e-06" iyz="5.8561e-09" izz="4.9520e-06"/>
    </inertial>
  </link>
  <!-- index fingertip frame (dex-urdf "index_tip" / "index_tip_head"), no geometry -->
  <joint name="index_tip" type="fixed">
    <parent link="fingertip"/>
    <child link="index_tip_head"/>
    <origin xyz="0 -0.048 0.015" rpy="0 0 0"/>
  </joint>
  <link name="index_tip_head"/>

  <!-- middle: motors 5, 4, 6, 7. Chain order palm -> leap_5 -> leap_4 -> leap_6 -> leap_7 (as in dex-urdf). -->
  <!-- leap_5 = dex-urdf joint "5" (middle forward (MCP flexion)) -->
  <joint name="leap_5" type="revolute">
    <parent link="palm"/>
    <child link="mcp_joint_2"/>
    <origin xyz="-0.0071 -0.0224 -0.0187" rpy="1.57079 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.314" upper="2.23" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="mcp_joint_2">
    <!-- fitted to dex-urdf visual mesh of "mcp_joint_2": extent x [-43.0, 10.0] y [-8.0, 62.5] z [-2.8, 33.0] mm; mass from dex-urdf -->
    <visual name="mcp_joint_2_box0">
      <origin xyz="-0.02605 0.0355 0.02885" rpy="0 0 0"/>
      <geometry><box size="0.0251 0.0242 0.0083"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_2_box0">
      <origin xyz="-0.02605 0.0355 0.02885" rpy="0 0 0"/>
      <geometry><box size="0.0251 0.0242 0.0083"/></geometry>
    </collision>
    <visual name="mcp_joint_2_box1">
      <origin xyz="-0.02715 0.03975 0.0146" rpy="0 0 0"/>
      <geometry><box size="0.0319 0.0457 0.0204"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_2_box1">
      <origin xyz="-0.02715 0.03975 0.0146" rpy="0 0 0"/>
      <geometry><box size="0.0319 0.0457 0.0204"/></geometry>
    </collision>
    <visual name="mcp_joint_2_box2">
      <origin xyz="-0.00065 0.00645 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0213 0.0291 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_2_box2">
      <origin xyz="-0.00065 0.00645 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0213 0.0291 0.0347"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.016926 0.026645 0.015819" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="1.9834e-05" ixy="8.9592e-06" ixz="5.5343e-07" iyy="1.3277e-05" iyz="-5.4818e-07" izz="2.6608e-05"/>
    </inertial>
  </link>
  <!-- leap_4 = dex-urdf joint "4" (middle side (MCP abduction)) -->
  <joint name="leap_4" type="revolute">
    <parent link="mcp_joint_2"/>
    <child link="pip_2"/>
    <origin xyz="-0.0122 0.0381 0.0145" rpy="-1.57079 0 1.57079"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="pip_2">
    <!-- fitted to dex-urdf visual mesh of "pip_2": extent x [-9.5, 24.5] y [-14.5, 15.1] z [-23.1, -0.1] mm; mass from dex-urdf -->
    <visual name="pip_2_box0">
      <origin xyz="0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="pip_2_box0">
      <origin xyz="0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.7594e-06" ixy="0" ixz="0" iyy="4.5238e-06" iyz="0" izz="5.4373e-06"/>
    </inertial>
  </link>
  <!-- leap_6 = dex-urdf joint "6" (middle PIP) -->
  <joint name="leap_6" type="revolute">
    <parent link="pip_2"/>
    <child link="dip_2"/>
    <origin xyz="0.015 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.506" upper="1.885" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="dip_2">
    <!-- fitted to dex-urdf visual mesh of "dip_2": extent x [-10.0, 24.5] y [-46.1, 8.0] z [-2.9, 31.7] mm; mass from dex-urdf -->
    <visual name="dip_2_box0">
      <origin xyz="-0.00005 -0.00745 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0309 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="dip_2_box0">
      <origin xyz="-0.00005 -0.00745 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0309 0.0347"/></geometry>
    </collision>
    <visual name="dip_2_box1">
      <origin xyz="0.00745 -0.03445 0.0141" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0233 0.0296"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="dip_2_box1">
      <origin xyz="0.00745 -0.03445 0.0141" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0233 0.0296"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.003864 -0.021539 0.014267" rpy="0 0 0"/>
      <mass value="0.037"/>
      <inertia ixx="1.2198e-05" ixy="1.8696e-06" ixz="2.4235e-08" iyy="6.1720e-06" iyz="-8.7246e-08" izz="1.1998e-05"/>
    </inertial>
  </link>
  <!-- leap_7 = dex-urdf joint "7" (middle DIP) -->
  <joint name="leap_7" type="revolute">
    <parent link="dip_2"/>
    <child link="fingertip_2"/>
    <origin xyz="0 -0.0361 0.0002" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.366" upper="2.042" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="fingertip_2">
    <!-- fitted to dex-urdf visual mesh of "fingertip_2": extent x [-11.2, 9.9] y [-49.5, 8.0] z [-2.8, 31.8] mm; mass from dex-urdf -->
    <visual name="fingertip_2_pad">
      <origin xyz="-0.00085 -0.0294 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0196 0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_2_pad">
      <origin xyz="-0.00085 -0.0294 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0196 0.0241"/></geometry>
    </collision>
    <visual name="fingertip_2_tip_flat_side">
      <origin xyz="-0.006 -0.0443 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_2_tip_flat_side">
      <origin xyz="-0.006 -0.0443 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0241"/></geometry>
    </collision>
    <visual name="fingertip_2_round_tip">
      <origin xyz="-0.00085 -0.03915 0.01455" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_2_round_tip">
      <origin xyz="-0.00085 -0.03915 0.01455" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0241"/></geometry>
    </collision>
    <visual name="fingertip_2_box0">
      <origin xyz="-0.00005 -0.00585 0.0145" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0277 0.0348"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_2_box0">
      <origin xyz="-0.00005 -0.00585 0.0145" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0277 0.0348"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.000798 -0.020913 0.014526" rpy="0 0 0"/>
      <mass value="0.016"/>
      <inertia ixx="5.6036e-06" ixy="-2.1969e-07" ixz="2.9077e-10" iyy="1.7139e-06" iyz="5.8561e-09" izz="4.9520e-06"/>
    </inertial>
  </link>
  <!-- middle fingertip frame (dex-urdf "middle_tip" / "middle_tip_head"), no geometry -->
  <joint name="middle_tip" type="fixed">
    <parent link="fingertip_2"/>
    <child link="middle_tip_head"/>
    <origin xyz="0 -0.048 0.015" rpy="0 0 0"/>
  </joint>
  <link name="middle_tip_head"/>

  <!-- ring: motors 9, 8, 10, 11. Chain order palm -> leap_9 -> leap_8 -> leap_10 -> leap_11 (as in dex-urdf). -->
  <!-- leap_9 = dex-urdf joint "9" (ring forward (MCP flexion)) -->
  <joint name="leap_9" type="revolute">
    <parent link="palm"/>
    <child link="mcp_joint_3"/>
    <origin xyz="-0.00709 -0.0678 -0.0187" rpy="1.57079 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.314" upper="2.23" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="mcp_joint_3">
    <!-- fitted to dex-urdf visual mesh of "mcp_joint_3": extent x [-43.0, 10.0] y [-8.0, 62.5] z [-2.8, 33.0] mm; mass from dex-urdf -->
    <visual name="mcp_joint_3_box0">
      <origin xyz="-0.02605 0.0355 0.02885" rpy="0 0 0"/>
      <geometry><box size="0.0251 0.0242 0.0083"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_3_box0">
      <origin xyz="-0.02605 0.0355 0.02885" rpy="0 0 0"/>
      <geometry><box size="0.0251 0.0242 0.0083"/></geometry>
    </collision>
    <visual name="mcp_joint_3_box1">
      <origin xyz="-0.02715 0.03975 0.0146" rpy="0 0 0"/>
      <geometry><box size="0.0319 0.0457 0.0204"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_3_box1">
      <origin xyz="-0.02715 0.03975 0.0146" rpy="0 0 0"/>
      <geometry><box size="0.0319 0.0457 0.0204"/></geometry>
    </collision>
    <visual name="mcp_joint_3_box2">
      <origin xyz="-0.00065 0.00645 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0213 0.0291 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="mcp_joint_3_box2">
      <origin xyz="-0.00065 0.00645 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0213 0.0291 0.0347"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.016926 0.026645 0.015819" rpy="0 0 0"/>
      <mass value="0.044"/>
      <inertia ixx="1.9834e-05" ixy="8.9592e-06" ixz="5.5343e-07" iyy="1.3277e-05" iyz="-5.4818e-07" izz="2.6608e-05"/>
    </inertial>
  </link>
  <!-- leap_8 = dex-urdf joint "8" (ring side (MCP abduction)) -->
  <joint name="leap_8" type="revolute">
    <parent link="mcp_joint_3"/>
    <child link="pip_3"/>
    <origin xyz="-0.0122 0.0381 0.0145" rpy="-1.57079 0 1.57079"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.047" upper="1.047" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="pip_3">
    <!-- fitted to dex-urdf visual mesh of "pip_3": extent x [-9.5, 24.5] y [-14.5, 15.1] z [-23.1, -0.1] mm; mass from dex-urdf -->
    <visual name="pip_3_box0">
      <origin xyz="0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="pip_3_box0">
      <origin xyz="0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.7594e-06" ixy="0" ixz="0" iyy="4.5238e-06" iyz="0" izz="5.4373e-06"/>
    </inertial>
  </link>
  <!-- leap_10 = dex-urdf joint "10" (ring PIP) -->
  <joint name="leap_10" type="revolute">
    <parent link="pip_3"/>
    <child link="dip_3"/>
    <origin xyz="0.015 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.506" upper="1.885" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="dip_3">
    <!-- fitted to dex-urdf visual mesh of "dip_3": extent x [-10.0, 24.5] y [-46.1, 8.0] z [-2.9, 31.7] mm; mass from dex-urdf -->
    <visual name="dip_3_box0">
      <origin xyz="-0.00005 -0.00745 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0309 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="dip_3_box0">
      <origin xyz="-0.00005 -0.00745 0.01445" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0309 0.0347"/></geometry>
    </collision>
    <visual name="dip_3_box1">
      <origin xyz="0.00745 -0.03445 0.0141" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0233 0.0296"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="dip_3_box1">
      <origin xyz="0.00745 -0.03445 0.0141" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0233 0.0296"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.003864 -0.021539 0.014267" rpy="0 0 0"/>
      <mass value="0.037"/>
      <inertia ixx="1.2198e-05" ixy="1.8696e-06" ixz="2.4235e-08" iyy="6.1720e-06" iyz="-8.7246e-08" izz="1.1998e-05"/>
    </inertial>
  </link>
  <!-- leap_11 = dex-urdf joint "11" (ring DIP) -->
  <joint name="leap_11" type="revolute">
    <parent link="dip_3"/>
    <child link="fingertip_3"/>
    <origin xyz="0 -0.03609 0.0002" rpy="0 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.366" upper="2.042" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="fingertip_3">
    <!-- fitted to dex-urdf visual mesh of "fingertip_3": extent x [-11.2, 9.9] y [-49.5, 8.0] z [-2.8, 31.8] mm; mass from dex-urdf -->
    <visual name="fingertip_3_pad">
      <origin xyz="-0.00085 -0.0294 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0196 0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_3_pad">
      <origin xyz="-0.00085 -0.0294 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0196 0.0241"/></geometry>
    </collision>
    <visual name="fingertip_3_tip_flat_side">
      <origin xyz="-0.006 -0.0443 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_3_tip_flat_side">
      <origin xyz="-0.006 -0.0443 0.01455" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0241"/></geometry>
    </collision>
    <visual name="fingertip_3_round_tip">
      <origin xyz="-0.00085 -0.03915 0.01455" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0241"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_3_round_tip">
      <origin xyz="-0.00085 -0.03915 0.01455" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0241"/></geometry>
    </collision>
    <visual name="fingertip_3_box0">
      <origin xyz="-0.00005 -0.00585 0.0145" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0277 0.0348"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="fingertip_3_box0">
      <origin xyz="-0.00005 -0.00585 0.0145" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0277 0.0348"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.000798 -0.020913 0.014526" rpy="0 0 0"/>
      <mass value="0.016"/>
      <inertia ixx="5.6036e-06" ixy="-2.1969e-07" ixz="2.9077e-10" iyy="1.7139e-06" iyz="5.8561e-09" izz="4.9520e-06"/>
    </inertial>
  </link>
  <!-- ring fingertip frame (dex-urdf "ring_tip" / "ring_tip_head"), no geometry -->
  <joint name="ring_tip" type="fixed">
    <parent link="fingertip_3"/>
    <child link="ring_tip_head"/>
    <origin xyz="0 -0.048 0.015" rpy="0 0 0"/>
  </joint>
  <link name="ring_tip_head"/>

  <!-- thumb: motors 12, 13, 14, 15. Chain order palm -> leap_12 -> leap_13 -> leap_14 -> leap_15 (as in dex-urdf). -->
  <!-- leap_12 = dex-urdf joint "12" (thumb 1st joint from the palm) -->
  <joint name="leap_12" type="revolute">
    <parent link="palm"/>
    <child link="thumb_temp_base"/>
    <origin xyz="-0.0693 -0.0012 -0.0216" rpy="0 1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.349" upper="2.094" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="thumb_temp_base">
    <!-- fitted to dex-urdf visual mesh of "thumb_temp_base": extent x [-24.4, 9.6] y [-14.5, 15.1] z [-23.0, 0.0] mm; mass from dex-urdf -->
    <visual name="thumb_temp_base_box0">
      <origin xyz="-0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_temp_base_box0">
      <origin xyz="-0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <geometry><box size="0.0341 0.0296 0.0231"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.00745 0.0003 -0.01155" rpy="0 0 0"/>
      <mass value="0.032"/>
      <inertia ixx="3.7594e-06" ixy="0" ixz="0" iyy="4.5238e-06" iyz="0" izz="5.4373e-06"/>
    </inertial>
  </link>
  <!-- leap_13 = dex-urdf joint "13" (thumb 2nd joint) -->
  <joint name="leap_13" type="revolute">
    <parent link="thumb_temp_base"/>
    <child link="thumb_pip"/>
    <origin xyz="0 0.0143 -0.013" rpy="1.57079 -1.57079 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-0.47" upper="2.443" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="thumb_pip">
    <!-- fitted to dex-urdf visual mesh of "thumb_pip": extent x [-10.0, 10.0] y [-17.3, 17.3] z [-24.9, 0.1] mm; mass from dex-urdf -->
    <visual name="thumb_pip_box0">
      <origin xyz="0 -0.01595 -0.0204" rpy="0 0 0"/>
      <geometry><box size="0.0168 0.0029 0.009"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_pip_box0">
      <origin xyz="0 -0.01595 -0.0204" rpy="0 0 0"/>
      <geometry><box size="0.0168 0.0029 0.009"/></geometry>
    </collision>
    <visual name="thumb_pip_box1">
      <origin xyz="-0.00005 0 -0.00795" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0348 0.0161"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_pip_box1">
      <origin xyz="-0.00005 0 -0.00795" rpy="0 0 0"/>
      <geometry><box size="0.0201 0.0348 0.0161"/></geometry>
    </collision>
    <visual name="thumb_pip_box2">
      <origin xyz="0 0.01585 -0.0204" rpy="0 0 0"/>
      <geometry><box size="0.0168 0.0029 0.009"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_pip_box2">
      <origin xyz="0 0.01585 -0.0204" rpy="0 0 0"/>
      <geometry><box size="0.0168 0.0029 0.009"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.000046 -0.000004 -0.008849" rpy="0 0 0"/>
      <mass value="0.003"/>
      <inertia ixx="4.2858e-07" ixy="0" ixz="1.2517e-10" iyy="1.9156e-07" iyz="-1.2517e-10" izz="4.3464e-07"/>
    </inertial>
  </link>
  <!-- leap_14 = dex-urdf joint "14" (thumb 3rd joint) -->
  <joint name="leap_14" type="revolute">
    <parent link="thumb_pip"/>
    <child link="thumb_dip"/>
    <origin xyz="0 0.0145 -0.017" rpy="-1.57079 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.20" upper="1.90" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="thumb_dip">
    <!-- fitted to dex-urdf visual mesh of "thumb_dip": extent x [-18.6, 9.9] y [-9.6, 54.5] z [-31.6, 3.0] mm; mass from dex-urdf -->
    <visual name="thumb_dip_box0">
      <origin xyz="-0.01445 0.0175 -0.01475" rpy="0 0 0"/>
      <geometry><box size="0.0083 0.0242 0.0251"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_dip_box0">
      <origin xyz="-0.01445 0.0175 -0.01475" rpy="0 0 0"/>
      <geometry><box size="0.0083 0.0242 0.0251"/></geometry>
    </collision>
    <visual name="thumb_dip_box1">
      <origin xyz="-0.0002 0.01 -0.014" rpy="0 0 0"/>
      <geometry><box size="0.0204 0.0392 0.0296"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_dip_box1">
      <origin xyz="-0.0002 0.01 -0.014" rpy="0 0 0"/>
      <geometry><box size="0.0204 0.0392 0.0296"/></geometry>
    </collision>
    <visual name="thumb_dip_box2">
      <origin xyz="-0.0002 0.042 -0.01425" rpy="0 0 0"/>
      <geometry><box size="0.0204 0.025 0.0347"/></geometry>
      <material name="leap_black"><color rgba="0.2 0.2 0.2 1"/></material>
    </visual>
    <collision name="thumb_dip_box2">
      <origin xyz="-0.0002 0.042 -0.01425" rpy="0 0 0"/>
      <geometry><box size="0.0204 0.025 0.0347"/></geometry>
    </collision>
    <inertial>
      <origin xyz="-0.001748 0.023017 -0.014177" rpy="0 0 0"/>
      <mass value="0.038"/>
      <inertia ixx="1.5157e-05" ixy="-3.2455e-07" ixz="-3.3718e-08" iyy="5.0334e-06" iyz="5.1686e-08" izz="1.4015e-05"/>
    </inertial>
  </link>
  <!-- leap_15 = dex-urdf joint "15" (thumb 4th joint, distal) -->
  <joint name="leap_15" type="revolute">
    <parent link="thumb_dip"/>
    <child link="thumb_fingertip"/>
    <origin xyz="0 0.0466 0.0002" rpy="0 0 3.14159"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.34" upper="1.88" effort="0.95" velocity="8.48"/>
  </joint>
  <link name="thumb_fingertip">
    <!-- fitted to dex-urdf visual mesh of "thumb_fingertip": extent x [-11.2, 18.4] y [-62.2, 9.4] z [-30.9, 2.1] mm; mass from dex-urdf -->
    <visual name="thumb_fingertip_pad">
      <origin xyz="-0.00085 -0.04195 -0.0144" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0199 0.0244"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="thumb_fingertip_pad">
      <origin xyz="-0.00085 -0.04195 -0.0144" rpy="0 0 0"/>
      <geometry><box size="0.0207 0.0199 0.0244"/></geometry>
    </collision>
    <visual name="thumb_fingertip_tip_flat_side">
      <origin xyz="-0.006 -0.057 -0.0144" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0244"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="thumb_fingertip_tip_flat_side">
      <origin xyz="-0.006 -0.057 -0.0144" rpy="0 0 0"/>
      <geometry><box size="0.0104 0.0104 0.0244"/></geometry>
    </collision>
    <visual name="thumb_fingertip_round_tip">
      <origin xyz="-0.00085 -0.05185 -0.0144" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0244"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="thumb_fingertip_round_tip">
      <origin xyz="-0.00085 -0.05185 -0.0144" rpy="0 0 0"/>
      <geometry><cylinder radius="0.01035" length="0.0244"/></geometry>
    </collision>
    <visual name="thumb_fingertip_box0">
      <origin xyz="0.00005 -0.0113 -0.01435" rpy="0 0 0"/>
      <geometry><box size="0.0203 0.0416 0.0331"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="thumb_fingertip_box0">
      <origin xyz="0.00005 -0.0113 -0.01435" rpy="0 0 0"/>
      <geometry><box size="0.0203 0.0416 0.0331"/></geometry>
    </collision>
    <visual name="thumb_fingertip_box1">
      <origin xyz="0.0143 -0.0176 -0.01485" rpy="0 0 0"/>
      <geometry><box size="0.0084 0.0242 0.0251"/></geometry>
      <material name="leap_white"><color rgba="0.9 0.9 0.9 1"/></material>
    </visual>
    <collision name="thumb_fingertip_box1">
      <origin xyz="0.0143 -0.0176 -0.01485" rpy="0 0 0"/>
      <geometry><box size="0.0084 0.0242 0.0251"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.000797 -0.026012 -0.014417" rpy="0 0 0"/>
      <mass value="0.049"/>
      <inertia ixx="2.3334e-05" ixy="-1.3091e-06" ixz="2.9104e-08" iyy="5.9646e-06" iyz="-1.1330e-09" izz="2.2291e-05"/>
    </inertial>
  </link>
  <!-- thumb fingertip frame (dex-urdf "thumb_tip" / "thumb_tip_head"), no geometry -->
  <joint name="thumb_tip" type="fixed">
    <parent link="thumb_fingertip"/>
    <child link="thumb_tip_head"/>
    <origin xyz="0 -0.06 -0.015" rpy="0 0 0"/>
  </joint>
  <link name="thumb_tip_head"/>

</robot>
