<?xml version="1.0"?>
<!-- The PUMA 560's waist, shoulder and elbow (joints 1–3), for dynamics: no meshes.

     Consensus standard-DH parameters and link inertias of Corke & Armstrong-Hélouvry (1994), as
     collected in the project's reference note on the PUMA 560. Each joint turns a massless link
     "joint_N_out" about its z axis; the fixed joint "dh_N" then carries the DH offsets
     (xyz = a 0 d, rpy = α 0 0, i.e. Tz(d)·Tx(a)·Rx(α)) to link_N, the DH frame of link N,
     in which its mass, COM and principal inertias are given exactly as published.
     The wrist (links 4–6, 0.82 + 0.34 + 0.09 = 1.25 kg) is a point mass at the wrist centre,
     d4 = 0.4318 m along z3. Motor inertia is not in the URDF: the compile config gives it
     as armature G²·Jm per joint.

     Limits: effort = AKB86 maximum torques (N·m); travel ±160°, −45°…225°, −225°…45° (rad,
     printed exactly as math.radians gives them); velocity = the load-side speed limits derived
     from the motor limits (Corke 1996), rad/s. -->
<robot name="puma560">
  <link name="base_link"/>

  <joint name="puma_joint_1" type="revolute">
    <parent link="base_link"/>
    <child link="joint_1_out"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="97.6" velocity="1.92" lower="-2.792526803190927" upper="2.792526803190927"/>
  </joint>
  <link name="joint_1_out"/>
  <joint name="dh_1" type="fixed">   <!-- d = 0, a = 0, α = π/2 -->
    <parent link="joint_1_out"/>
    <child link="link_1"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
  </joint>
  <link name="link_1">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>
    </inertial>
  </link>

  <joint name="puma_joint_2" type="revolute">
    <parent link="link_1"/>
    <child link="joint_2_out"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="186.4" velocity="1.51" lower="-0.7853981633974483" upper="3.9269908169872414"/>
  </joint>
  <link name="joint_2_out"/>
  <joint name="dh_2" type="fixed">   <!-- d = 0, a = 0.4318, α = 0 -->
    <parent link="joint_2_out"/>
    <child link="link_2"/>
    <origin xyz="0.4318 0 0" rpy="0 0 0"/>
  </joint>
  <link name="link_2">
    <inertial>
      <origin xyz="-0.3638 0.006 0.2275" rpy="0 0 0"/>
      <mass value="17.4"/>
      <inertia ixx="0.13" ixy="0" ixz="0" iyy="0.524" iyz="0" izz="0.539"/>
    </inertial>
  </link>

  <joint name="puma_joint_3" type="revolute">
    <parent link="link_2"/>
    <child link="joint_3_out"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="89.4" velocity="2.40" lower="-3.9269908169872414" upper="0.7853981633974483"/>
  </joint>
  <link name="joint_3_out"/>
  <joint name="dh_3" type="fixed">   <!-- d = 0.15005, a = 0.0203, α = −π/2 -->
    <parent link="joint_3_out"/>
    <child link="link_3"/>
    <origin xyz="0.0203 0 0.15005" rpy="-1.5707963267948966 0 0"/>
  </joint>
  <link name="link_3">
    <inertial>
      <origin xyz="-0.0203 -0.0141 0.070" rpy="0 0 0"/>
      <mass value="4.8"/>
      <inertia ixx="0.066" ixy="0" ixz="0" iyy="0.086" iyz="0" izz="0.0125"/>
    </inertial>
  </link>

  <joint name="wrist_centre_joint" type="fixed">
    <parent link="link_3"/>
    <child link="wrist_centre"/>
    <origin xyz="0 0 0.4318" rpy="0 0 0"/>
  </joint>
  <link name="wrist_centre">   <!-- links 4–6 as a point mass -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.25"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
</robot>
