<?xml version="1.0"?>
<!-- Franka Emika Panda with a RealSense D435i on the hand (eye-in-hand), written for gazegrasp
     from the published kinematics (Franka control parameters, franka_description names).
     Collision geometry is simple convex shapes; masses are the identified values (not official).
     The TCP is 0.1034 m along the hand z axis; the camera looks along the hand z axis. -->
<robot name="panda">
  <material name="white"><color rgba="0.92 0.92 0.92 1"/></material>
  <material name="black"><color rgba="0.12 0.12 0.12 1"/></material>
  <material name="grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <link name="panda_link0">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.63"/><inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/></inertial>
    <visual><origin xyz="-0.03 0 0.07" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.14"/></geometry><material name="white"/></visual>
    <collision><origin xyz="-0.03 0 0.07" rpy="0 0 0"/><geometry><cylinder radius="0.07" length="0.14"/></geometry></collision>
  </link>
  <link name="panda_link1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="4.971"/><inertia ixx="0.07" ixy="0" ixz="0" iyy="0.07" iyz="0" izz="0.009"/></inertial>
    <visual><origin xyz="0 0 -0.12" rpy="0 0 0"/><geometry><capsule radius="0.06" length="0.14"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.12" rpy="0 0 0"/><geometry><capsule radius="0.06" length="0.14"/></geometry></collision>
  </link>
  <link name="panda_link2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.647"/><inertia ixx="0.007" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.007"/></inertial>
    <visual><origin xyz="0 -0.1 0" rpy="1.5707963267948966 0 0"/><geometry><capsule radius="0.06" length="0.12"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 -0.1 0" rpy="1.5707963267948966 0 0"/><geometry><capsule radius="0.06" length="0.12"/></geometry></collision>
  </link>
  <link name="panda_link3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="3.229"/><inertia ixx="0.037" ixy="0" ixz="0" iyy="0.036" iyz="0" izz="0.011"/></inertial>
    <visual><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><capsule radius="0.06" length="0.1"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.07" rpy="0 0 0"/><geometry><capsule radius="0.06" length="0.1"/></geometry></collision>
  </link>
  <link name="panda_link4">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="3.588"/><inertia ixx="0.026" ixy="0" ixz="0" iyy="0.026" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.065"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.065"/></geometry></collision>
  </link>
  <link name="panda_link5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.226"/><inertia ixx="0.036" ixy="0" ixz="0" iyy="0.032" iyz="0" izz="0.008"/></inertial>
    <visual><origin xyz="0 0 -0.18" rpy="0 0 0"/><geometry><capsule radius="0.055" length="0.2"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 -0.18" rpy="0 0 0"/><geometry><capsule radius="0.055" length="0.2"/></geometry></collision>
  </link>
  <link name="panda_link6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.667"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.005"/></inertial>
    <visual><origin xyz="0.044 0 0" rpy="0 1.5707963267948966 0"/><geometry><capsule radius="0.05" length="0.088"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0.044 0 0" rpy="0 1.5707963267948966 0"/><geometry><capsule radius="0.05" length="0.088"/></geometry></collision>
  </link>
  <link name="panda_link7">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.736"/><inertia ixx="0.006" ixy="0" ixz="0" iyy="0.004" iyz="0" izz="0.004"/></inertial>
    <visual><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.1"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><cylinder radius="0.045" length="0.1"/></geometry></collision>
  </link>
  <link name="panda_link8">
  </link>
  <link name="panda_hand">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.73"/><inertia ixx="0.0025" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0025"/></inertial>
    <visual><origin xyz="0 0 0.0315" rpy="0 0 0"/><geometry><box size="0.06 0.2 0.053"/></geometry><material name="white"/></visual>
    <collision><origin xyz="0 0 0.0315" rpy="0 0 0"/><geometry><box size="0.06 0.2 0.053"/></geometry></collision>
  </link>
  <link name="panda_hand_tcp">
  </link>
  <link name="panda_leftfinger">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.015"/><inertia ixx="2.4e-06" ixy="0" ixz="0" iyy="2.4e-06" iyz="0" izz="1e-06"/></inertial>
    <visual><origin xyz="0 0.009 0.0338" rpy="0 0 0"/><geometry><box size="0.02 0.018 0.0676"/></geometry><material name="black"/></visual>
    <collision><origin xyz="0 0.009 0.0338" rpy="0 0 0"/><geometry><box size="0.02 0.018 0.0676"/></geometry></collision>
  </link>
  <link name="panda_rightfinger">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.015"/><inertia ixx="2.4e-06" ixy="0" ixz="0" iyy="2.4e-06" iyz="0" izz="1e-06"/></inertial>
    <visual><origin xyz="0 -0.009 0.0338" rpy="0 0 0"/><geometry><box size="0.02 0.018 0.0676"/></geometry><material name="black"/></visual>
    <collision><origin xyz="0 -0.009 0.0338" rpy="0 0 0"/><geometry><box size="0.02 0.018 0.0676"/></geometry></collision>
  </link>
  <link name="camera_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.072"/><inertia ixx="5e-05" ixy="0" ixz="0" iyy="1e-05" iyz="0" izz="5e-05"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.025 0.09 0.025"/></geometry><material name="grey"/></visual>
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><box size="0.025 0.09 0.025"/></geometry></collision>
  </link>
  <link name="camera_color_optical_frame">
  </link>
  <joint name="panda_joint1" type="revolute">
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
  </joint>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
  </joint>
  <joint name="panda_finger_joint1" type="prismatic">
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0" upper="0.04" effort="100" velocity="0.2"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.04" effort="100" velocity="0.2"/>
    <mimic joint="panda_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <joint name="camera_joint" type="fixed">
    <origin xyz="0.07 0 0.03" rpy="0 -1.5707963267948966 0"/>
    <parent link="panda_hand"/>
    <child link="camera_link"/>
  </joint>
  <joint name="camera_color_optical_joint" type="fixed">
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 -1.5707963267948966"/>
    <parent link="camera_link"/>
    <child link="camera_color_optical_frame"/>
  </joint>
</robot>
