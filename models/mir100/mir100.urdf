<?xml version="1.0"?>
<!-- MiR100 base for troca-drake, written from the published dimensions
     (890 x 580 mm footprint, deck at 352 mm, about 67 kg, two SICK S300 on the
     front-left and rear-right corners).  The planar motion is a prismatic x,
     prismatic y, revolute yaw chain driven by implicit PD actuators; the
     driver keeps it non-holonomic by commanding rotate-drive-rotate motions.
     The intermediate links carry 0.5 kg so SAP stays well conditioned. -->
<robot name="mir100" xmlns:drake="http://drake.mit.edu">
  <link name="base_x">
    <inertial><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="base_y">
    <inertial><mass value="0.5"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0.176"/>
      <mass value="67.0"/>
      <inertia ixx="2.5700" iyy="5.1144" izz="6.3008" ixy="0" ixz="0" iyz="0"/>
    </inertial>
    <visual name="body">
      <origin xyz="0 0 0.19599999999999998"/>
      <geometry><box size="0.89 0.58 0.312"/></geometry>
      <material name="mir_grey"><color rgba="0.78 0.79 0.80 1"/></material>
    </visual>
    <visual name="deck">
      <origin xyz="0 0 0.347"/>
      <geometry><box size="0.87 0.5599999999999999 0.01"/></geometry>
      <material name="deck_dark"><color rgba="0.2 0.2 0.22 1"/></material>
    </visual>
    <visual name="bumper_light">
      <origin xyz="0 0 0.06"/>
      <geometry><box size="0.9 0.59 0.02"/></geometry>
      <material name="status_blue"><color rgba="0.1 0.45 0.9 1"/></material>
    </visual>
    <visual name="wheel_0">
      <origin xyz="0.0 0.2225 0.0625" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.0625" length="0.04"/></geometry>
      <material name="rubber"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <visual name="wheel_1">
      <origin xyz="0.0 -0.2225 0.0625" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.0625" length="0.04"/></geometry>
      <material name="rubber"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <visual name="wheel_2">
      <origin xyz="0.36 0.22 0.04" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.04" length="0.03"/></geometry>
      <material name="rubber"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <visual name="wheel_3">
      <origin xyz="0.36 -0.22 0.04" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.04" length="0.03"/></geometry>
      <material name="rubber"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <visual name="wheel_4">
      <origin xyz="-0.36 0.22 0.04" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.04" length="0.03"/></geometry>
      <material name="rubber"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <visual name="wheel_5">
      <origin xyz="-0.36 -0.22 0.04" rpy="1.570796 0 0"/>
      <geometry><cylinder radius="0.04" length="0.03"/></geometry>
      <material name="rubber"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <visual name="slot_0">
      <origin xyz="-0.05 0.14 0.357"/>
      <geometry><box size="0.19 0.19 0.01"/></geometry>
      <material name="slot"><color rgba="0.25 0.25 0.3 1"/></material>
    </visual>
    <visual name="slot_1">
      <origin xyz="-0.05 -0.14 0.357"/>
      <geometry><box size="0.19 0.19 0.01"/></geometry>
      <material name="slot"><color rgba="0.25 0.25 0.3 1"/></material>
    </visual>
    <visual name="slot_2">
      <origin xyz="-0.27 0.14 0.357"/>
      <geometry><box size="0.19 0.19 0.01"/></geometry>
      <material name="slot"><color rgba="0.25 0.25 0.3 1"/></material>
    </visual>
    <visual name="slot_3">
      <origin xyz="-0.27 -0.14 0.357"/>
      <geometry><box size="0.19 0.19 0.01"/></geometry>
      <material name="slot"><color rgba="0.25 0.25 0.3 1"/></material>
    </visual>
    <visual name="laser_front">
      <origin xyz="0.445 0.29 0.2"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
      <material name="sick_yellow"><color rgba="0.95 0.8 0.1 1"/></material>
    </visual>
    <visual name="laser_back">
      <origin xyz="-0.445 -0.29 0.2"/>
      <geometry><cylinder radius="0.05" length="0.12"/></geometry>
      <material name="sick_yellow"><color rgba="0.95 0.8 0.1 1"/></material>
    </visual>
    <visual name="camera_left_mast">
      <origin xyz="0.3 0.22 0.5509999999999999"/>
      <geometry><box size="0.03 0.03 0.398"/></geometry>
      <material name="mast"><color rgba="0.6 0.6 0.6 1"/></material>
    </visual>
    <visual name="camera_left">
      <origin xyz="0.3 0.22 0.75" rpy="0 0 1.047198"/>
      <geometry><box size="0.05 0.09 0.04"/></geometry>
      <material name="camera_black"><color rgba="0.05 0.05 0.05 1"/></material>
    </visual>
    <visual name="camera_right_mast">
      <origin xyz="0.3 -0.22 0.5509999999999999"/>
      <geometry><box size="0.03 0.03 0.398"/></geometry>
      <material name="mast"><color rgba="0.6 0.6 0.6 1"/></material>
    </visual>
    <visual name="camera_right">
      <origin xyz="0.3 -0.22 0.75" rpy="0 0 -1.047198"/>
      <geometry><box size="0.05 0.09 0.04"/></geometry>
      <material name="camera_black"><color rgba="0.05 0.05 0.05 1"/></material>
    </visual>
  </link>
  <joint name="x" type="prismatic">
    <parent link="world"/><child link="base_x"/>
    <axis xyz="1 0 0"/><limit lower="-1000" upper="1000" effort="20000" velocity="1.5"/>
  </joint>
  <joint name="y" type="prismatic">
    <parent link="base_x"/><child link="base_y"/>
    <axis xyz="0 1 0"/><limit lower="-1000" upper="1000" effort="20000" velocity="1.5"/>
  </joint>
  <joint name="yaw" type="continuous">
    <parent link="base_y"/><child link="base_link"/>
    <axis xyz="0 0 1"/><limit effort="5000" velocity="1.0"/>
  </joint>
  <frame name="laser_front" link="base_link" xyz="0.4450 0.2900 0.2000" rpy="0 0.000000 0.785398"/>
  <frame name="laser_back" link="base_link" xyz="-0.4450 -0.2900 0.2000" rpy="0 0.000000 -2.356194"/>
  <frame name="camera_left" link="base_link" xyz="0.3000 0.2200 0.7500" rpy="-1.832596 0 -0.523599"/>
  <frame name="camera_right" link="base_link" xyz="0.3000 -0.2200 0.7500" rpy="-1.832596 0 -2.617994"/>
  <frame name="arm_mount" link="base_link" xyz="0.2500 0.0000 0.3520" rpy="0 0.000000 0.000000"/>
  <frame name="slot_0" link="base_link" xyz="-0.0500 0.1400 0.4720" rpy="0 0.000000 0.000000"/>
  <frame name="slot_1" link="base_link" xyz="-0.0500 -0.1400 0.4720" rpy="0 0.000000 0.000000"/>
  <frame name="slot_2" link="base_link" xyz="-0.2700 0.1400 0.4720" rpy="0 0.000000 0.000000"/>
  <frame name="slot_3" link="base_link" xyz="-0.2700 -0.1400 0.4720" rpy="0 0.000000 0.000000"/>
  <transmission name="x_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="x"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="x_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="y_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="y"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="y_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
  <transmission name="yaw_transmission">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="yaw"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="yaw_motor"><mechanicalReduction>1</mechanicalReduction></actuator>
  </transmission>
</robot>
