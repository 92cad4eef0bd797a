<?xml version="1.0"?>
<!--
  UR3 (Universal Robots) for the dlo workbench.
  Link and joint names follow the UR ROS description (base_link, shoulder_pan_joint ... wrist_3_link, tool0).
  Joint origins are built from UR3's published DH parameters so forward kinematics equals the UR
  controller's (DH) convention exactly:
    d1 = 0.1519, a2 = -0.24365, a3 = -0.21325, d4 = 0.11235, d5 = 0.08535, d6 = 0.0819 [m]
    alpha = pi/2, 0, 0, pi/2, -pi/2, 0
  base_link is the controller's base frame (the dataset's arm base frame is this one turned 180 deg about z).
  tool0 is the tool flange (DH frame 6): z out of the flange.
  Joint limits: +-2 pi on every joint (as the UR ROS description); velocity 180 deg/s (base, shoulder, elbow)
  and 360 deg/s (wrists); effort 56, 56, 28, 12, 12, 12 N m (UR3 datasheet).
  Visual geometry: cylinders close to the real link sizes (base 128 mm, joints 91 / 76 / 64 mm), for drawing.
  tests/robot_kinematics.rs checks forward kinematics of this file against an independent DH computation.
-->
<robot name="ur3">
  <material name="blue"><color rgba="0.35 0.55 0.8 1"/></material>
  <material name="grey"><color rgba="0.75 0.75 0.75 1"/></material>
  <material name="dark"><color rgba="0.25 0.25 0.28 1"/></material>
  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.043" rpy="0 0 0"/>
      <geometry><cylinder radius="0.064" length="0.086"/></geometry>
      <material name="dark"/>
    </visual>
  </link>
  <link name="shoulder_link">
    <visual>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0455" length="0.13"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.0455" length="0.12"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
  <link name="upper_arm_link">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.0455" length="0.12"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="-0.121825 0 0" rpy="0 1.570796327 0"/>
      <geometry><cylinder radius="0.032" length="0.24365"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="-0.24365 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.038" length="0.1"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
  <link name="forearm_link">
    <visual>
      <origin xyz="-0.106625 0 0" rpy="0 1.570796327 0"/>
      <geometry><cylinder radius="0.027" length="0.21325"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin xyz="-0.21325 0 0.056175" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.09"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
  <link name="wrist_1_link">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.09"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="0 -0.042675 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.032" length="0.08535"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
  <link name="wrist_2_link">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.09"/></geometry>
      <material name="blue"/>
    </visual>
    <visual>
      <origin xyz="0 0.04095 0" rpy="1.570796327 0 0"/>
      <geometry><cylinder radius="0.032" length="0.0819"/></geometry>
      <material name="blue"/>
    </visual>
  </link>
  <link name="wrist_3_link">
    <visual>
      <origin xyz="0 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.032" length="0.02"/></geometry>
      <material name="grey"/>
    </visual>
  </link>
  <link name="tool0">
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.1519" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="56" velocity="3.14159"/>
  </joint>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="56" velocity="3.14159"/>
  </joint>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="-0.24365 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.14159"/>
  </joint>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="-0.21325 0 0.11235" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="12" velocity="6.28319"/>
  </joint>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 -0.08535 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="12" velocity="6.28319"/>
  </joint>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0.0819 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="12" velocity="6.28319"/>
  </joint>
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
</robot>
