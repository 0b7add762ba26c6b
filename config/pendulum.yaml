# Compile configuration of the default pendulum tables (compile_tables --config ...), through
# the sparse, dimension-generic pipeline (cell_tables/pipeline/, the PUMA's too).
# Units are in the key names; lists hold one value per joint. Unknown or missing keys are errors.
model:
  kind: serial_arm               # a URDF's joints through Pinocchio, as every robot's
  params:
    # The paper's pendulum: 1 kg at 1 m, τmax = 15 N·m > m g l = 9.81 N·m (it can hold any
    # angle, the paper's swath); the effort and position limits are the URDF's <limit>.
    urdf_file: robots/pendulum.urdf   # relative to this folder; its SHA-256 is stored in the tables
    active_joints: [pendulum_joint]
    locked_joints: {}
    payload_link: pendulum_link  # a payload (payload_kg, 0 here) sits at the bob: a mismatch
    payload_com_m: [0.0, 0.0, -1.0]
  evaluation: closed_form        # closed_form (numpy) or closed_form_numba (the same source, numba)
timing:
  dt_cell_s: 0.01                # cell-map interval Δt = the controller period: a decision every period
  integration_step_s: 0.001      # RK4 step; must divide dt_cell_s
task:
  # At rest, left of the axis of symmetry (starts) and right of it (targets), as in the paper.
  starts_rad: [-1.2, -0.9, -0.6, -0.3]
  targets_rad: [0.3, 0.6, 0.9, 1.2]
  return_trips: true             # target → start too (the demo goes back): starts are targets
  position_range_rad: null       # rest positions the swath serves; null: span of starts/targets
swath:
  # The samples: one-switch time-optimal trajectories between rest positions this far apart
  # over the position range (every rest-to-rest move of the range lies between them).
  rest_spacing_rad: 0.05
  position_spacing_rad: [0.02]   # largest gap between position cell centres (one on each rest target)
  min_position_spacing_rad: [0.012]  # rest targets closer than this share one position centre
  velocity_spacing_rads: [0.1]   # the velocity cells
  velocity_zero_width_rads: [0.25]  # the rest velocity cell: > one Δt of full effort's Δq̇ (0.25)
  position_margin_rad: [0.1]     # swath beyond the samples' positions (overshoot, mismatch)
  velocity_margin_rads: [0.3]    # swath beyond the samples' speeds
  rest_position_radius_rad: [0.04]   # a box around every rest target is in the swath
  rest_velocity_radius_rads: [0.2]
transitions:
  n_samples: 16                  # Sobol points per cell, integrated one Δt under every input
  seed: 0
schedules:
  # every_cell: every position cell centre in the range is a rest target (any rest target in
  # the range is served: the controller picks the target set at or just beyond it in the
  # direction of approach); task: the task targets only.
  rest_targets: every_cell
  target_position_radius_rad: [0.02]  # a target set: rest cells with centres this close
  target_velocity_radius_rads: [0.0]
  exit_accel_rad_s2: [5.0]       # the swath's boundary cost: a double-integrator bound at this
  exit_penalty_steps: 100.0      # acceleration, plus this many Δt steps
  # Every task's law on the Δt grid (cell_tables/moves.py): the closed-form one-switch
  # optimum snapped onto the grid, followed while the measured cell is the anticipated one;
  # a deviation replans through the cells. false: the cell schedules alone.
  moves: true
output:
  table_file: pendulum_tables.npz
