# Compile configuration of the default pendulum tables (cmc-compile --config ...).
# Units are in the key names. Unknown or missing keys are errors.
model:
  kind: pendulum
  params:
    mass_kg: 1.0
    length_m: 1.0
    gravity_mps2: 9.81
    effort_limit_nm: 15.0        # > m g l = 9.81 N·m: can hold any angle (the paper's swath)
timing:
  dt_cell_s: 0.05                # cell-map interval Δt
  integration_step_s: 0.005      # RK4 step; must divide dt_cell_s
task:
  # At rest, left of the axis of symmetry (starts) and right of it (targets), as in the paper.
  starts_rad: [-1.2, -0.9, -0.6, -0.3]
  targets_rad: [0.3, 0.6, 0.9, 1.2]
  return_trips: true             # the swath also covers target → start (the demo goes back)
cells:
  position_spacing_rad: 0.08     # largest gap between position cell centres
  velocity_levels: 5             # velocity cell centres: 0 and ± 5 quantiles of |q̇| on the swath
  swath_margin_cells: 2          # cells kept around the time-optimal trajectories
transitions:
  samples_per_axis: 5            # generalized mapping: 5 × 5 sample points per cell
schedules:
  max_switches: null             # null: true minimum time; 1: the paper's one-switch schedules
  target_cells: all              # all: every cell can be a target; task: only the task targets
  forbidden_cells: []            # travel limits, as cell ids
  generalized_discount: 0.8      # generalized-mapping schedules: maximise E[0.8^T · arrival]
output:
  table_file: pendulum_tables.npz
