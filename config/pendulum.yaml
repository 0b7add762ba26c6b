# Compile configuration of the default pendulum tables (compile_tables --config ...).
# Units are in the key names. Unknown or missing keys are errors.
model:
  kind: pendulum
  params:
    mass_kg: 1.0
    length_m: 1.0
    gravity_mps2: 9.81
    effort_limit_nm: 15.0        # > m g l = 9.81 N·m: can hold any angle (the paper's swath)
timing:
  dt_cell_s: 0.01                # cell-map interval Δt = the controller period: a decision every period
  integration_step_s: 0.001      # RK4 step; must divide dt_cell_s
task:
  # At rest, left of the axis of symmetry (starts) and right of it (targets), as in the paper.
  starts_rad: [-1.2, -0.9, -0.6, -0.3]
  targets_rad: [0.3, 0.6, 0.9, 1.2]
  return_trips: true             # target → start too (the demo goes back): starts are targets
  position_range_rad: null       # rest positions the swath serves; null: span of starts/targets
cells:
  kind: rest_to_rest             # every rest-to-rest move in the range; or trajectory_quantiles
  position_spacing_rad: 0.02     # largest gap between position cell centres (one on each target)
  min_position_spacing_rad: 0.012  # targets closer than this share one position centre
  velocity_zero_width_rads: 0.25 # the rest velocity cell: > one Δt of full effort's Δq̇ (0.25)
  velocity_spacing_rads: 0.1     # the other velocity cells
  position_margin_rad: 0.1       # swath beyond the position range (overshoot, mismatch)
  velocity_margin_cells: 3       # swath beyond the time-optimal trajectories' speeds
transitions:
  mapping: interpolation         # generalized mapping: interpolation (Kushner–Dupuis) or samples
  samples_per_axis: 5            # samples mapping only: 5 × 5 sample points per cell
schedules:
  nominal: false                 # simple-cell-mapping schedules (the paper's; need Δt ≫ cell crossing)
  max_switches: null             # nominal only: null true minimum time; 1: one-switch schedules
  generalized_objective: expected_time  # minimise E[time to target]; or discounted_arrival
  generalized_discount: null     # discounted_arrival only: maximise E[γ^T · arrival]
  target_cells: task             # task: a target set per task target; all: every cell a target
  target_position_radius_rad: 0.02  # task target set: rest cells with centres this close
  forbidden_cells: []            # travel limits, as cell ids
  # Every task's law on the Δt grid (cell_tables/moves.py): the closed-form one-switch
  # optimum snapped onto the grid, followed while the measured cell is the anticipated one;
  # a deviation replans through the cells. false: the cell schedules alone.
  moves: true
output:
  table_file: pendulum_tables.npz
  store_transitions: false       # keep the transition table in the file (Table-1 analysis)
