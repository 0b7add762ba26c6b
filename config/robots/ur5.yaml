# The UR5's model section (cell_tables.models.model_from_file): its shoulder pan, shoulder
# lift and elbow driven, the wrist locked. A compile config for the UR5 takes this section as
# its `model:`. Effort (150 N·m), velocity (3.15 rad/s) and position limits (±2π, ±2π, ±π) are
# the URDF's <limit>.
model:
  kind: serial_arm
  params:
    urdf_file: robots/ur5/ur5_robot.urdf   # vendored unchanged from example-robot-data 6.0.0
    active_joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint]
    # The wrist of UR's home pose [0, −π/2, 0, −π/2, 0, 0]; its links (5.0 kg with tool0's
    # frame) become part of the forearm.
    locked_joints: {wrist_1_joint: -1.5707963267948966, wrist_2_joint: 0.0, wrist_3_joint: 0.0}
    # The URDF gives no motor inertia: armature 0 (joint-side rotor inertias, if known, go here).
    armature_kgm2: [0.0, 0.0, 0.0]
    payload_link: tool0          # a payload (payload_kg, 0 here) at the tool flange
    payload_com_m: [0.0, 0.0, 0.0]
  evaluation: closed_form
