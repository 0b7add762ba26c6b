# Compile configuration of the PUMA 560 tables (joints 1–3, 6-D state), for
# `compile_tables --config config/puma560.yaml --out-dir build/puma`.
# Units are in the key names; per-joint lists are joints 1, 2, 3. Unknown or missing keys are
# errors.
model:
  kind: serial_arm               # a URDF's joints through Pinocchio (cell_tables.serial_arm)
  params:
    urdf_file: robots/puma560.urdf   # relative to this folder; its SHA-256 is stored in the tables
    active_joints: [puma_joint_1, puma_joint_2, puma_joint_3]
    locked_joints: {}            # the URDF has joints 1–3 only (the wrist is a point mass)
    # Motor inertia as armature G²·Jm: G = (−62.6111, 107.815, −53.7063), the consensus
    # Jm = 200e-6 kg·m² per motor (AKB86's [291, 409, 299]e-6 would be one override).
    armature_kgm2: [0.784029968642, 2.324814845, 0.576873331938]
    payload_link: link_3         # a payload (payload_kg, 0 here) sits at the wrist centre,
    payload_com_m: [0.0, 0.0, 0.4318]  # d4 along z3 of link 3's DH frame
    # The URDF carries the published load-side speed limits (1.92, 1.51, 2.40 rad/s). These
    # tables and their OCP optimum (T*) have always assumed none, and the shipped moves reach
    # ~5 rad/s. Finite limits would be state constraints of the OCP, the swath, the
    # transitions and fine motion, held by the compiled moves' interior torques (as the
    # UR5's are, config/ur5.yaml, docs/your_arm.md); kept off here so that the PUMA's
    # results stay comparable with every earlier measurement.
    velocity_limits_rads: [.inf, .inf, .inf]
    # Effort and position limits: the URDF's <limit> (AKB86 torques, ±160°, −45…225°, −225…45°).
  evaluation: closed_form_numba  # closed_form (numpy) or closed_form_numba (the same source, numba)
tasks_file: puma560_tasks.yaml   # relative to this file's folder: configurations and moves
optimum:
  # The swath's trajectories: the plain minimum-time OCP (torque and joint limits only). The
  # tables apply full ±τmax bang-bang inputs and the plant has no speed limit, so these are
  # the trajectories the controller can follow; a speed-limited optimum needs interior
  # torques on its constrained arcs, which no bang-bang input holds.
  n_intervals: 40
  sample_step_s: 0.001           # the OCP's efforts re-integrated (RK4) at this step: the samples
  # Then solved again on the Δt grid, bang-bang wherever it can be (Σ(1 − τ²/τmax²) minimised
  # in ⌈(1 + slack) T*/Δt⌉ steps): the tube follows moves the 8 inputs can hold.
  seeds: bang_bang
  bang_bang_slack: 0.03
  # The compiled moves (cell_tables/moves.py): each task's open-loop law on the Δt grid, the
  # optimum's efforts tracked in ⌈(1 + moves_slack) T*/Δt⌉ steps (one more per failed solve),
  # stored in integer ticks with the cell of every step. The controller follows it while the
  # measured cell is the anticipated one and replans through the cells on a deviation; its
  # trajectory joins the swath's samples. false: the cell schedules alone.
  moves: true
  moves_slack: 0.005
  # m > 0: the moves (their OCP and grid law) solved at (1 − m)·τmax, leaving m·τmax for a
  # controller that tracks them (cell_controller: move_tracking_omega_rads > 0). 0 here:
  # measured on the shipped set (docs/puma560.md, "Tracked moves") m = 0.05 / 0.1 / 0.3 cost
  # plant = model 1.045 / 1.077 / 1.239 (against 1.030) and did not lower the mismatch's
  # median (1.38–1.46 against 1.38).
  moves_effort_margin: 0.0
timing:
  dt_cell_s: 0.01                # Δt = the controller period
  integration_step_s: 0.005      # RK4 step of the compile (2 per Δt: ~1e-5 rad, ≪ a cell)
cells:
  # 0.12 rad / 1.2 rad/s: finer cells switch closer to the optimum (settled/T* median 1.263
  # at 0.15 / 1.5, 1.225 here, 1.214 at 0.10 / 1.0); the tube is one cell wide either way, so
  # it narrows with them and more moves leave it (docs/puma560.md).
  position_spacing_rad: [0.12, 0.12, 0.12]    # largest position cell (a centre on every target)
  velocity_spacing_rads: [1.2, 1.2, 1.9]      # velocity cells
  velocity_zero_width_rads: [0.96, 0.96, 1.44]  # the rest velocity cell
  position_margin_rad: [0.12, 0.12, 0.12]     # tube half-width around the trajectories
  velocity_margin_rads: [1.2, 1.2, 1.9]
  rest_position_radius_rad: [0.2, 0.2, 0.2]   # box around every rest target in the swath
  rest_velocity_radius_rads: [1.0, 1.0, 1.6]
transitions:
  n_samples: 16                  # scrambled Sobol points per cell (a power of 2), any dimension
  # The cell-exit mapping: each point is integrated Δt by Δt until it leaves its cell, as the
  # controller holds a cell's input while the state stays in it; at most this many Δt (the
  # slowest crossing of a velocity cell, 1.2 rad/s at ~19 rad/s², is ~6). 1: one-Δt mapping.
  max_dwell_steps: 12
  seed: 0
schedules:
  # The target set: the cell holding the rest state and the ring of its neighbours (centres
  # within one cell spacing per axis); fine motion takes over from any of them.
  target_position_radius_rad: [0.13, 0.13, 0.13]   # just over one cell spacing
  target_velocity_radius_rads: [1.3, 1.3, 2.0]
  # A list (rad/s², per joint) adds, within the position radius, the cells moving towards the
  # target no faster than braking at it stops them there (sqrt(2 a |e|)): the cells may hand
  # over at speed instead of braking to the ring's velocity first. null: not used.
  target_braking_accel_rad_s2: [19.0, 27.0, 85.0]
  # The hand-over cost: each target cell is worth the Δt steps fine motion takes to settle
  # from its centre, run in closed loop on the model with the fine_motion law and gains of
  # this node-parameters file (the nodes' own), at most handover_max_steps; the schedules
  # then minimise arrival plus hand-over. null: 0 in every target cell (the time to the set).
  handover_fine_motion: puma560_nodes.yaml
  handover_max_steps: 60
  # A cell expected to need more than this to its target has no way there (the pipeline's
  # default: 10 s). 3 s is over four times the longest move's T* (0.67 s, the long set):
  # the long set's value iteration then stops in 491/450 sweeps, not 1224/1392, with the
  # same results; the shipped set's tables are the same arrays (its values stay ≤ 123 steps).
  horizon_s: 3.0
  exit_accel_rad_s2: [19.0, 27.0, 85.0]  # leaving the swath: per-joint double-integrator bound
  exit_penalty_steps: 20.0               # … plus this many Δt steps
  exit_halo_cells: 1.5           # > 0: a sample leaving the swath within this many cell sides
  halo_penalty_steps: 2.0        # of a cell centre lands in that cell, at this many Δt steps
refinement:
  passes: 1                      # split the intervals where images spread or the input changes
  split_fraction: 0.2            # per axis, this share of the flagged intervals is halved
growth:
  # Closed-loop growth: roll the compiled policy out on the model from every task's start (and
  # perturbed_starts seeded draws within ± perturb_fraction of each start cell's half-sides),
  # add the visited states to the swath's samples, recompile; `rounds` times.
  rounds: 0
  perturbed_starts: 0
  perturb_fraction: 1.0
  max_steps: 100                 # rollout horizon, Δt steps
  max_outside_steps: 8           # … of which at most this many outside the swath (its frontier)
  seed: 0
compute:
  chunk_cells: 2048              # cells per chunk (memory ~ chunk · 8 inputs · 17 states)
  workers: null                  # local processes (null: every core); --scheduler for Dask
output:
  table_file: puma560_tables.npz
