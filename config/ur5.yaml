# Compile configuration of the UR5 tables (example-robot-data's UR5, joints 1–3 driven, the
# wrist locked; a 6-D state), for `compile_tables --config config/ur5.yaml --out-dir build/ur5`.
# The same keys as config/puma560.yaml (documented there); what differs is said here. Units are
# in the key names; per-joint lists are joints 1, 2, 3.
model:
  kind: serial_arm
  params:
    urdf_file: robots/ur5/ur5_robot.urdf   # vendored unchanged from example-robot-data 6.0.0
    active_joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint]
    # The wrist at UR's home pose [0, −π/2, 0, −π/2, 0, 0]; its links join the forearm.
    locked_joints: {wrist_1_joint: -1.5707963267948966, wrist_2_joint: 0.0, wrist_3_joint: 0.0}
    armature_kgm2: [0.0, 0.0, 0.0]   # the URDF gives no motor inertia
    payload_link: tool0
    payload_com_m: [0.0, 0.0, 0.0]
    # Effort (150 N·m), velocity (3.15 rad/s) and position limits (±2π, ±2π, ±π): the URDF's
    # <limit>, all honoured. The velocity limit binds on every move (T* is mostly a cruise at
    # it): it is a state constraint of the OCPs, of the swath (no cell beyond it) and of the
    # transitions (a sample beyond it is forbidden), and the compiled moves hold it with the
    # optimum's interior torques.
  evaluation: closed_form_numba
tasks_file: ur5_tasks.yaml
optimum:
  n_intervals: 40
  sample_step_s: 0.001
  # The swath's trajectories: the velocity-limited minimum-time OCP itself. Its cruise arcs
  # need interior torques, which no ±τmax input holds, so the tube follows the optimum and
  # the compiled moves (below) supply those torques.
  seeds: min_time
  moves: true
  moves_slack: 0.005
  # The move laws keep 0.5 % under the velocity limits: they are solved at the Δt grid's
  # nodes, the plant integrates finer in between.
  moves_velocity_fraction: 0.995
timing:
  dt_cell_s: 0.01
  integration_step_s: 0.005
cells:
  position_spacing_rad: [0.12, 0.12, 0.12]
  # Velocity cells up to the limit: edges at ±0.4, ±1.4, ±2.4, then ±3.15 (the limit is an
  # edge; no cell lies beyond it).
  velocity_spacing_rads: [1.0, 1.0, 1.0]
  velocity_zero_width_rads: [0.8, 0.8, 0.8]
  position_margin_rad: [0.12, 0.12, 0.12]
  velocity_margin_rads: [1.0, 1.0, 1.0]
  rest_position_radius_rad: [0.2, 0.2, 0.2]
  rest_velocity_radius_rads: [1.0, 1.0, 1.0]
transitions:
  n_samples: 16
  max_dwell_steps: 12
  seed: 0
schedules:
  target_position_radius_rad: [0.13, 0.13, 0.13]
  target_velocity_radius_rads: [1.1, 1.1, 1.1]
  # Braking and exit bounds under the smallest rest accelerations over the tasks (the pan's
  # ~36 rad/s² with the arm stretched; shoulder and elbow ≥ 220 / 400 rad/s²).
  target_braking_accel_rad_s2: [30.0, 150.0, 300.0]
  handover_fine_motion: ur5_nodes.yaml
  handover_max_steps: 60
  exit_accel_rad_s2: [30.0, 150.0, 300.0]
  exit_penalty_steps: 20.0
  exit_halo_cells: 1.5
  halo_penalty_steps: 2.0
refinement:
  # None: the compiled moves carry every move (12 of 12 through the nodes either way), and
  # a refinement pass (130 180 cells against 83 846) costs ~4 of the compile's 10 minutes.
  passes: 0
  split_fraction: 0.2
growth:
  rounds: 0
  perturbed_starts: 0
  perturb_fraction: 1.0
  max_steps: 100
  max_outside_steps: 8
  seed: 0
compute:
  chunk_cells: 2048
  workers: 1
output:
  table_file: ur5_tables.npz
