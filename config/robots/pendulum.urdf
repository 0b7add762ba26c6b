<?xml version="1.0"?>
<!-- The driven pendulum of the paper, for dynamics: θ̈ = τ/(m l²) − (g/l) sin θ with
     m = 1 kg, l = 1 m (g = 9.81 m/s² is the model's gravity along −z).

     A point mass m at distance l below the joint: θ = 0 hangs straight down, and θ turns it
     about +y, so the mass is at (−l sin θ, 0, −l cos θ) and gravity's effort is m g l sin θ.
     effort = τmax = 15 N·m > m g l = 9.81 N·m: it can hold any angle. The URDF requires a
     velocity limit for a revolute joint; 100 rad/s is far beyond any swath's speed (the
     pendulum tables reach ~10 rad/s), so it is no constraint. -->
<robot name="pendulum">
  <link name="base_link"/>
  <joint name="pendulum_joint" type="revolute">
    <parent link="base_link"/>
    <child link="pendulum_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit effort="15" velocity="100" lower="-3.141592653589793" upper="3.141592653589793"/>
  </joint>
  <link name="pendulum_link">
    <inertial>
      <origin xyz="0 0 -1" rpy="0 0 0"/>
      <mass value="1"/>
      <inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/>
    </inertial>
  </link>
</robot>
