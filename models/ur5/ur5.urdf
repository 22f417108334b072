<?xml version="1.0"?>
<!--
  UR5 arm with a simple two-finger gripper, written for troca-drake from the
  published UR5 DH table (d1 0.089159, a2 -0.425, a3 -0.39225, d4 0.10915,
  d5 0.09465, d6 0.0823; alpha pi/2, 0, 0, pi/2, -pi/2, 0), link masses and
  joint limits (180 deg/s; 150 N.m on the base joints, 28 N.m on the wrists).

  Each link frame is the DH frame of the previous joint turned by its joint
  angle, so base_link = DH frame 0 and tool0 = DH frame 6 exactly (see
  troca_drake/systems/ur5_kinematics.py).  Inertias are those of solid
  cylinders of the link's mass and size.  tcp is GRIPPER_LENGTH (0.12 m, see
  robot_geometry.py) along tool0's +z, between the finger tips.
  Visual geometry only: grasping is a custody change, not contact.
-->
<robot name="ur5">

  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.00809" ixy="0" ixz="0" iyy="0.00809" iyz="0" izz="0.01125"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <geometry><cylinder radius="0.075" length="0.086"/></geometry>
      <material name="ur_grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.141592653589793"/>
  </joint>

  <link name="shoulder_link">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="3.7"/>
      <inertia ixx="0.00777" ixy="0" ixz="0" iyy="0.00777" iyz="0" izz="0.00666"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.12"/></geometry>
      <material name="ur_blue"><color rgba="0.25 0.45 0.7 1"/></material>
    </visual>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0.089159" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150.0" velocity="3.141592653589793"/>
  </joint>

  <link name="upper_arm_link">
    <inertial>
      <origin xyz="-0.2125 0 0" rpy="0 0 0"/>
      <mass value="8.393"/>
      <inertia ixx="0.012237" ixy="0" ixz="0" iyy="0.132451" iyz="0" izz="0.132451"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.065" length="0.14"/></geometry>
      <material name="ur_blue"><color rgba="0.25 0.45 0.7 1"/></material>
    </visual>
    <visual>
      <origin xyz="-0.2125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.054" length="0.425"/></geometry>
      <material name="ur_grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
    <visual>
      <origin xyz="-0.425 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.055" length="0.12"/></geometry>
      <material name="ur_blue"><color rgba="0.25 0.45 0.7 1"/></material>
    </visual>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150.0" velocity="3.141592653589793"/>
  </joint>

  <link name="forearm_link">
    <inertial>
      <origin xyz="-0.196125 0 0" rpy="0 0 0"/>
      <mass value="2.275"/>
      <inertia ixx="0.00182" ixy="0" ixz="0" iyy="0.030079" iyz="0" izz="0.030079"/>
    </inertial>
    <visual>
      <origin xyz="-0.196125 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.04" length="0.39225"/></geometry>
      <material name="ur_grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.141592653589793"/>
  </joint>

  <link name="wrist_1_link">
    <inertial>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.001717" ixy="0" ixz="0" iyy="0.001717" iyz="0" izz="0.000975"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.055" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.11"/></geometry>
      <material name="ur_blue"><color rgba="0.25 0.45 0.7 1"/></material>
    </visual>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0 0.10915" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.141592653589793"/>
  </joint>

  <link name="wrist_2_link">
    <inertial>
      <origin xyz="0 0 0.047" rpy="0 0 0"/>
      <mass value="1.219"/>
      <inertia ixx="0.001399" ixy="0" ixz="0" iyy="0.001399" iyz="0" izz="0.000975"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.047" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.0947"/></geometry>
      <material name="ur_blue"><color rgba="0.25 0.45 0.7 1"/></material>
    </visual>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28.0" velocity="3.141592653589793"/>
  </joint>

  <link name="wrist_3_link">
    <inertial>
      <origin xyz="0 0 0.041" rpy="0 0 0"/>
      <mass value="0.1879"/>
      <inertia ixx="0.000172" ixy="0" ixz="0" iyy="0.000172" iyz="0" izz="0.000132"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.041" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0375" length="0.0823"/></geometry>
      <material name="ur_grey"><color rgba="0.55 0.57 0.6 1"/></material>
    </visual>
  </link>

  <!-- tool0 = DH frame 6 (the UR flange). -->
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.0823" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>

  <!-- Two-finger gripper: palm on the flange, fingers along tool y, tips past the tcp. -->
  <joint name="tool0-gripper_fixed_joint" type="fixed">
    <parent link="tool0"/>
    <child link="gripper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gripper">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.000875" ixy="0" ixz="0" iyy="0.000875" iyz="0" izz="0.00075"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><box size="0.06 0.21 0.04"/></geometry>
      <material name="gripper_black"><color rgba="0.15 0.15 0.15 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 0.09 0.095" rpy="0 0 0"/>
      <geometry><box size="0.04 0.015 0.11"/></geometry>
      <material name="gripper_black"><color rgba="0.15 0.15 0.15 1"/></material>
    </visual>
    <visual>
      <origin xyz="0 -0.09 0.095" rpy="0 0 0"/>
      <geometry><box size="0.04 0.015 0.11"/></geometry>
      <material name="gripper_black"><color rgba="0.15 0.15 0.15 1"/></material>
    </visual>
  </link>

  <!-- Tool centre point: the package grasp point (top-face centre) when held. -->
  <joint name="gripper-tcp_fixed_joint" type="fixed">
    <parent link="gripper"/>
    <child link="tcp"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
  </joint>
  <link name="tcp"/>

  <transmission type="SimpleTransmission" name="shoulder_pan_trans">
    <actuator name="shoulder_pan_motor"/>
    <joint name="shoulder_pan_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="shoulder_lift_trans">
    <actuator name="shoulder_lift_motor"/>
    <joint name="shoulder_lift_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="elbow_trans">
    <actuator name="elbow_motor"/>
    <joint name="elbow_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_1_trans">
    <actuator name="wrist_1_motor"/>
    <joint name="wrist_1_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_2_trans">
    <actuator name="wrist_2_motor"/>
    <joint name="wrist_2_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
  <transmission type="SimpleTransmission" name="wrist_3_trans">
    <actuator name="wrist_3_motor"/>
    <joint name="wrist_3_joint"/>
    <mechanicalReduction>1</mechanicalReduction>
  </transmission>
</robot>
