<?xml version="1.0"?>
<!--
  UR5 (CB3) with a simple parallel gripper holding a hollow cylinder, for drake-swing
  (Myhre and Egeland, section 5.3: part loading onto a swinging conveyor trolley).

  Kinematic and mass parameters: Universal Robots, "DH parameters for calculations of
  kinematics and dynamics", UR5 / CB3 column (standard DH):
      i   theta_i  d_i [m]    a_i [m]    alpha_i [rad]  mass [kg]  CoM in DH frame i [m]
      1   q1       0.089159   0          pi/2           3.7        [0, -0.02561, 0.00193]
      2   q2       0          -0.425     0              8.393      [0.2125, 0, 0.11336]
      3   q3       0          -0.39225   0              2.275      [0.15, 0, 0.0265]
      4   q4       0.10915    0          pi/2           1.219      [0, -0.0018, 0.01634]
      5   q5       0.09465    0          -pi/2          1.219      [0, 0.0018, 0.01634]
      6   q6       0.0823     0          0              0.1879     [0, 0, -0.001159]
  A_i(q_i) = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i) is the pose of DH frame i in DH frame i-1;
  DH frame 0 is base_link. All theta offsets are 0: each URDF joint angle equals theta_i.

  Link frames. A URDF child link frame coincides with its joint frame, and the joint axis
  passes through that origin. DH joint i turns about z_{i-1}, and for links 2 and 3 (a_i != 0)
  that axis does not pass through the origin of DH frame i, so a URDF link frame cannot be
  DH frame i itself. Instead link i's frame L_i is DH frame i-1 turned by q_i about its z:
      X_{L(i-1) L(i)} = C_{i-1} Rz(q_i),   C_i = Tz(d_i) Tx(a_i) Rx(alpha_i) (constant part of A_i),
  so each joint origin below is C_{i-1} (the previous DH row), every joint axis is z, and
  DH frame i = L_i C_i. tool0 = wrist_3_link C_6 is DH frame 6, hence
  X_{base tool0} = A1(q1)...A6(q6) exactly (tests/test_ur5_model.py checks this).

  Centres of mass: taken as published, in DH frame i, and mapped to L_i by C_i
  (p_LiCm = C_i p_FiCm); e.g. link 2: [0.2125, 0, 0.11336] in F2 -> [-0.2125, 0, 0.11336] in
  L2 because F2 sits at x = a2 = -0.425 in L2 with the same axes. Assumption: the published
  CoM vectors use the same DH frames as the table above. They are consistent with it: the
  link-2/3 CoM lie on +x_i between their two joints (link 2 at its midpoint), close to the
  UR5 tube offsets along the joint axes (0.13585 m and 0.01615 m), and link 1's CoM is
  0.026 m below the shoulder axis (y1 = base z).

  Rotational inertia: not published by Universal Robots. Approximation: each link is a solid
  cylinder of the published mass, I_axis = m r^2 / 2, I_perp = m (3 r^2 + l^2) / 12, about the
  CoM, with (axis in L_i, r, l) = link1 (z, 0.06, 0.15), link2 (x, 0.054, 0.425),
  link3 (x, 0.04, 0.39225), link4 (y, 0.045, 0.12), link5 (y, 0.045, 0.12),
  link6 (z, 0.0375, 0.035). Solid cylinders always satisfy the triangle inequality.
  base_link is welded to the world by the user; its 4.0 kg is nominal (it never moves).

  Limits (UR5 CB3): +-2 pi on all joints, 3.15 rad/s (180 deg/s) on all joints,
  effort 150 N m (base, shoulder, elbow) and 28 N m (wrists).

  Geometry: simple cylinders and boxes of roughly the link sizes, not the UR meshes.
  The whole robot (links, gripper, cylinder) is one collision filter group that ignores itself.
-->
<robot name="ur5" xmlns:drake="http://drake.mit.edu">
  <material name="ur_grey"><color rgba="0.7 0.7 0.7 1"/></material>
  <material name="ur_blue"><color rgba="0.25 0.45 0.7 1"/></material>
  <material name="gripper_dark"><color rgba="0.2 0.2 0.2 1"/></material>
  <material name="aluminium"><color rgba="0.85 0.85 0.88 1"/></material>

  <!-- Base: DH frame 0, z along the shoulder pan axis. -->
  <link name="base_link">
    <inertial>
      <!-- Nominal; solid cylinder r 0.075, l 0.06. -->
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.006825" ixy="0" ixz="0" iyy="0.006825" iyz="0" izz="0.01125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.06"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.06"/></geometry>
    </collision>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>  <!-- C_0 = identity -->
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>

  <!-- L1 = DH frame 0 turned by q1. The shoulder lift axis (z1) runs along -y at z = d1. -->
  <link name="shoulder_link">
    <inertial>
      <!-- CoM [0, -0.02561, 0.00193] in F1 = C_1 [0, 0, 0.089159], Rx(pi/2). -->
      <origin xyz="0 -0.00193 0.063549" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.0102675" ixy="0" ixz="0" iyy="0.0102675" iyz="0" izz="0.00666"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.06"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <visual>
      <origin xyz="0 -0.01 0.089159" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.06"/></geometry>
    </collision>
    <collision>
      <origin xyz="0 -0.01 0.089159" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder radius="0.06" length="0.14"/></geometry>
    </collision>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.089159" rpy="1.5707963267948966 0 0"/>  <!-- C_1 -->
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>

  <!-- L2 = DH frame 1 turned by q2: z along the shoulder axis, the arm runs to x = a2.
       The tube sits 0.13585 m out along z (UR5 shoulder offset). -->
  <link name="upper_arm_link">
    <inertial>
      <!-- CoM [0.2125, 0, 0.11336] in F2 = C_2 [-0.425, 0, 0], same axes. -->
      <origin xyz="-0.2125 0 0.11336" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.012237" ixy="0" ixz="0" iyy="0.132451" iyz="0" izz="0.132451"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.13585" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.054" length="0.425"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <visual>
      <origin xyz="-0.425 0 0.13585" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.13585" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.2125 0 0.13585" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.054" length="0.425"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.425 0 0.13585" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
    </collision>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>  <!-- C_2 -->
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>

  <!-- L3 = DH frame 2 turned by q3: the forearm runs to x = a3, its tube 0.01615 m out along z
       (shoulder offset 0.13585 minus elbow offset 0.1197). -->
  <link name="forearm_link">
    <inertial>
      <!-- CoM [0.15, 0, 0.0265] in F3 = C_3 [-0.39225, 0, 0], same axes. -->
      <origin xyz="-0.24225 0 0.0265" rpy="0 0 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.00182" ixy="0" ixz="0" iyy="0.0300793" iyz="0" izz="0.0300793"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.01615" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <visual>
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <visual>
      <origin xyz="-0.39225 0 0.01615" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.01615" rpy="0 0 0"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.196125 0 0.01615" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
    </collision>
    <collision>
      <origin xyz="-0.39225 0 0.01615" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.09"/></geometry>
    </collision>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>  <!-- C_3 -->
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.15"/>
  </joint>

  <!-- L4 = DH frame 3 turned by q4: z along the wrist 1 axis; the wrist 2 axis (z4) runs along
       -y at z = d4. -->
  <link name="wrist_1_link">
    <inertial>
      <!-- CoM [0, -0.0018, 0.01634] in F4 = C_4 [0, 0, 0.10915], Rx(pi/2). -->
      <origin xyz="0 -0.01634 0.10735" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.00207992" ixy="0" ixz="0" iyy="0.00123424" iyz="0" izz="0.00207992"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.09" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.12"/></geometry>
    </collision>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>  <!-- C_4 -->
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.15"/>
  </joint>

  <!-- L5 = DH frame 4 turned by q5: z along the wrist 2 axis; the wrist 3 axis (z5) runs along
       +y at z = d5. -->
  <link name="wrist_2_link">
    <inertial>
      <!-- CoM [0, 0.0018, 0.01634] in F5 = C_5 [0, 0, 0.09465], Rx(-pi/2). -->
      <origin xyz="0 0.01634 0.09285" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.00207992" ixy="0" ixz="0" iyy="0.00123424" iyz="0" izz="0.00207992"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.11"/></geometry>
      <material name="ur_blue"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder radius="0.045" length="0.11"/></geometry>
    </collision>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="-1.5707963267948966 0 0"/>  <!-- C_5 -->
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.15"/>
  </joint>

  <!-- L6 = DH frame 5 turned by q6: z along the wrist 3 axis; the tool flange is at z = d6. -->
  <link name="wrist_3_link">
    <inertial>
      <!-- CoM [0, 0, -0.001159] in F6 = C_6 [0, 0, 0.0823], same axes. -->
      <origin xyz="0 0 0.081141" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="8.52401e-05" ixy="0" ixz="0" iyy="8.52401e-05" iyz="0" izz="0.000132117"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06465" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0353"/></geometry>
      <material name="ur_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06465" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0353"/></geometry>
    </collision>
  </link>

  <!-- tool0 = DH frame 6 (tool flange). Massless frame link. -->
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>  <!-- C_6 -->
  </joint>
  <link name="tool0"/>

  <!-- Parallel gripper as one rigid link, frame = tool0. Palm 0.08 x 0.04 x 0.03 (0.4 kg) on
       the flange; two fingers 0.01 x 0.02 x 0.10 (0.1 kg each) along tool0 z whose inner faces
       (x = +-0.02) clamp the cylinder's outer surface over z in [0.10, 0.13]. Inertia: the
       three uniform boxes combined about their common CoM. -->
  <joint name="tool0-gripper_fixed_joint" type="fixed">
    <parent link="tool0"/>
    <child link="gripper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gripper">
    <inertial>
      <origin xyz="0 0 0.0366666666667" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00082" ixy="0" ixz="0" iyy="0.0011" iyz="0" izz="0.0004"/>
    </inertial>
    <visual name="palm">
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><box size="0.08 0.04 0.03"/></geometry>
      <material name="gripper_dark"/>
    </visual>
    <visual name="finger_left">
      <origin xyz="0.025 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.01 0.02 0.10"/></geometry>
      <material name="gripper_dark"/>
    </visual>
    <visual name="finger_right">
      <origin xyz="-0.025 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.01 0.02 0.10"/></geometry>
      <material name="gripper_dark"/>
    </visual>
    <collision name="palm">
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><box size="0.08 0.04 0.03"/></geometry>
    </collision>
    <collision name="finger_left">
      <origin xyz="0.025 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.01 0.02 0.10"/></geometry>
    </collision>
    <collision name="finger_right">
      <origin xyz="-0.025 0 0.08" rpy="0 0 0"/>
      <geometry><box size="0.01 0.02 0.10"/></geometry>
    </collision>
  </link>

  <!-- Hollow aluminium cylinder (paper 5.3: inner diameter 22 mm), outer diameter 40 mm,
       length 50 mm, axis = tool0 z, occupying z in [0.10, 0.15] from tool0; its frame is at
       the tube's centre with tool0's axes. Mass = 2700 kg/m^3 * pi (0.020^2 - 0.011^2) * 0.05
       = 0.118328 kg; thick-walled tube inertia Izz = m (ri^2 + ro^2) / 2,
       Ixx = Iyy = m (3 (ri^2 + ro^2) + l^2) / 12.
       Drake has no hollow primitive: the wall is a ring of 16 boxes (radial 0.009 m, length
       0.05 m) whose inner faces are tangent to r = 0.011 m and outer faces at r = 0.020 m; the
       tangential width 2 * 0.011 * tan(pi/16) = 0.004376072082 m makes neighbouring inner edges
       meet, so the ring is closed (a regular 16-gon of apothem 0.011 m). The bore therefore
       admits the trolley's 8 mm x 8 mm hook bar (half-diagonal 5.66 mm). -->
  <joint name="gripper-cylinder_fixed_joint" type="fixed">
    <parent link="gripper"/>
    <child link="cylinder"/>
    <origin xyz="0 0 0.125" rpy="0 0 0"/>
  </joint>
  <link name="cylinder">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.118328"/>
      <inertia ixx="4.00639e-05" ixy="0" ixz="0" iyy="4.00639e-05" iyz="0" izz="3.08245e-05"/>
    </inertial>
    <visual name="wall_00">
      <origin xyz="0.015500000000 0.000000000000 0" rpy="0 0 0.000000000000"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_01">
      <origin xyz="0.014320132754 0.005931593202 0" rpy="0 0 0.392699081699"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_02">
      <origin xyz="0.010960155108 0.010960155108 0" rpy="0 0 0.785398163397"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_03">
      <origin xyz="0.005931593202 0.014320132754 0" rpy="0 0 1.178097245096"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_04">
      <origin xyz="0.000000000000 0.015500000000 0" rpy="0 0 1.570796326795"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_05">
      <origin xyz="-0.005931593202 0.014320132754 0" rpy="0 0 1.963495408494"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_06">
      <origin xyz="-0.010960155108 0.010960155108 0" rpy="0 0 2.356194490192"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_07">
      <origin xyz="-0.014320132754 0.005931593202 0" rpy="0 0 2.748893571891"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_08">
      <origin xyz="-0.015500000000 0.000000000000 0" rpy="0 0 3.141592653590"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_09">
      <origin xyz="-0.014320132754 -0.005931593202 0" rpy="0 0 3.534291735289"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_10">
      <origin xyz="-0.010960155108 -0.010960155108 0" rpy="0 0 3.926990816987"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_11">
      <origin xyz="-0.005931593202 -0.014320132754 0" rpy="0 0 4.319689898686"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_12">
      <origin xyz="-0.000000000000 -0.015500000000 0" rpy="0 0 4.712388980385"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_13">
      <origin xyz="0.005931593202 -0.014320132754 0" rpy="0 0 5.105088062083"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_14">
      <origin xyz="0.010960155108 -0.010960155108 0" rpy="0 0 5.497787143782"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <visual name="wall_15">
      <origin xyz="0.014320132754 -0.005931593202 0" rpy="0 0 5.890486225481"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
      <material name="aluminium"/>
    </visual>
    <collision name="wall_00">
      <origin xyz="0.015500000000 0.000000000000 0" rpy="0 0 0.000000000000"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_01">
      <origin xyz="0.014320132754 0.005931593202 0" rpy="0 0 0.392699081699"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_02">
      <origin xyz="0.010960155108 0.010960155108 0" rpy="0 0 0.785398163397"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_03">
      <origin xyz="0.005931593202 0.014320132754 0" rpy="0 0 1.178097245096"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_04">
      <origin xyz="0.000000000000 0.015500000000 0" rpy="0 0 1.570796326795"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_05">
      <origin xyz="-0.005931593202 0.014320132754 0" rpy="0 0 1.963495408494"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_06">
      <origin xyz="-0.010960155108 0.010960155108 0" rpy="0 0 2.356194490192"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_07">
      <origin xyz="-0.014320132754 0.005931593202 0" rpy="0 0 2.748893571891"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_08">
      <origin xyz="-0.015500000000 0.000000000000 0" rpy="0 0 3.141592653590"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_09">
      <origin xyz="-0.014320132754 -0.005931593202 0" rpy="0 0 3.534291735289"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_10">
      <origin xyz="-0.010960155108 -0.010960155108 0" rpy="0 0 3.926990816987"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_11">
      <origin xyz="-0.005931593202 -0.014320132754 0" rpy="0 0 4.319689898686"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_12">
      <origin xyz="-0.000000000000 -0.015500000000 0" rpy="0 0 4.712388980385"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_13">
      <origin xyz="0.005931593202 -0.014320132754 0" rpy="0 0 5.105088062083"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_14">
      <origin xyz="0.010960155108 -0.010960155108 0" rpy="0 0 5.497787143782"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
    <collision name="wall_15">
      <origin xyz="0.014320132754 -0.005931593202 0" rpy="0 0 5.890486225481"/>
      <geometry><box size="0.009 0.004376072082 0.05"/></geometry>
    </collision>
  </link>

  <!-- On the cylinder axis at the open front face (z = 0.15 m from tool0), tool0's axes:
       z along the axis, pointing away from the robot. Massless frame link. -->
  <joint name="cylinder-cylinder_mouth_fixed_joint" type="fixed">
    <parent link="cylinder"/>
    <child link="cylinder_mouth"/>
    <origin xyz="0 0 0.025" rpy="0 0 0"/>
  </joint>
  <link name="cylinder_mouth"/>

  <!-- One JointActuator per revolute joint (Drake reads the effort limit from <limit>). -->
  <transmission name="shoulder_pan_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_pan_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_pan_motor"/>
  </transmission>
  <transmission name="shoulder_lift_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="shoulder_lift_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="shoulder_lift_motor"/>
  </transmission>
  <transmission name="elbow_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="elbow_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="elbow_motor"/>
  </transmission>
  <transmission name="wrist_1_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_1_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_1_motor"/>
  </transmission>
  <transmission name="wrist_2_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_2_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_2_motor"/>
  </transmission>
  <transmission name="wrist_3_trans">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="wrist_3_joint">
      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>
    </joint>
    <actuator name="wrist_3_motor"/>
  </transmission>

  <!-- No self-collision anywhere on the robot, gripper and cylinder: the link housings overlap
       by design and the fingers touch the cylinder. -->
  <drake:collision_filter_group name="ur5_self">
    <drake:member link="base_link"/>
    <drake:member link="shoulder_link"/>
    <drake:member link="upper_arm_link"/>
    <drake:member link="forearm_link"/>
    <drake:member link="wrist_1_link"/>
    <drake:member link="wrist_2_link"/>
    <drake:member link="wrist_3_link"/>
    <drake:member link="tool0"/>
    <drake:member link="gripper"/>
    <drake:member link="cylinder"/>
    <drake:member link="cylinder_mouth"/>
    <drake:ignored_collision_filter_group name="ur5_self"/>
  </drake:collision_filter_group>
</robot>
