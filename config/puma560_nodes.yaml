# Node parameters of the PUMA 560 (joints 1–3) run (ROS 2 params-file format), used by
# `bringup --robot puma560` and by the in-process loop of the benchmark.
# tables_file / tasks_file are given on the command line (bringup --tables/--tasks).
sim_plant:
  ros__parameters:
    model_kind: serial_arm
    model_config: puma560.yaml     # its model section: the URDF, active joints, armature
    initial_position: [-0.2, 1.0, -1.2]   # ready_centre: the tour's first start, at rest
    initial_velocity: [0.0, 0.0, 0.0]
    publish_period_s: 0.01         # = controller period = the tables' Δt (0.01 s)
    integration_step_s: 0.001
    command_timeout_s: 0.1
    lockstep_timeout_s: 1.0
cell_controller:
  ros__parameters:
    controller_period_s: 0.01
    policy: generalized            # the sparse tables hold expected-time schedules only
    state_timeout_s: 0.5
    # A lost move (the state left the thin 6-D tube) goes on to the target under fine
    # motion, whose law reaches it from anywhere in the joint range; the task is then
    # reported as recovered (no arrival through the cells).
    on_lost: target
    # A deviation from a compiled move (the measured cell not the anticipated one, ±2
    # steps): fine motion takes the arm to the target from there. The cell schedules from a
    # deviation (move_deviation: cells) switch on the cells' sides and hand over moving;
    # under the mismatch that settled later (median 1.49 against 1.38).
    move_deviation: fine_motion
    # With move_replanning false: track the compiled moves (cell_controller.core.move_tracking:
    # step k's effort corrected by computed torque, ω = 25 rad/s, towards its reference state,
    # the move going on step by step in time while every joint is within the tube; needs
    # tables of format 6). Under the mismatch (2 kg payload + published friction,
    # unmodelled) the arm lags the reference by up to 1–1.5 rad on the long moves, and a move
    # handed to fine motion at a narrower tube settles later: settled/T* median shipped /
    # second / long 1.392 / 1.366 / 1.485 with this tube, 1.382 / 1.366 / 1.544 at 0.3 rad /
    # 4 rad/s, 1.380 / 1.481 / 1.526 open loop (0); the time-optimal servo alone, the best
    # peer, 1.412 / 1.457 / 1.536.
    # Plant = model: the same as open loop (no move leaves its cells). A state outside the
    # swath still ends the move (docs/puma560.md, "Tracked moves"). backend: c follows the
    # moves open loop: it needs move_replanning: false and move_tracking_omega_rads: 0.
    move_tracking_omega_rads: 25.0
    move_tracking_tube_position_rad: 1.5
    move_tracking_tube_velocity_rads: 20.0
    # Re-plan each compiled move every period instead (cell_controller.core.move_replanning;
    # the tracking above is then unused): the payload and the friction identified during the
    # move, the move's switch times and last two steps re-solved on them on a worker thread,
    # one period ahead, within the joint limits; handed to fine motion when the plan has run
    # out. Plant = model it is the compiled move; under the mismatch it settles sooner than
    # the tracking on all three sets (docs/puma560.md, "Re-planned in the nodes"). Each
    # decision waits for its plan (move_replanning_wait_s < 0): deterministic in lockstep;
    # for a real-time loop set a deadline (e.g. 0.008 s), past which the plan held goes on.
    move_replanning: true
    move_replanning_wait_s: -1.0
fine_motion:
  ros__parameters:
    # A proximate time-optimal servo per joint through the inverse dynamics (the braking
    # curve of each joint's usable acceleration, computed torque with these gains near the
    # target; α = 2·kp/kd² = 0.89 ≤ 1). With the compiled moves the arm is handed over at
    # rest on the target (plant = model) or at a deviation (move_deviation: fine_motion);
    # from a deviation under a mismatched plant (2 kg payload + friction) it settles sooner
    # than the rollout servo (settled/T* median 1.38 against 1.45, benchmark --only puma
    # runs both alone too).
    # observer_time_constant_s: the servo's disturbance observer
    # (cell_controller.core.disturbance_observer; negative or absent: off). Off here: under
    # the mismatch it settled later (shipped set, median 1.750 everywhere / 1.391 on joints
    # within 0.03 rad of the target, against 1.380 off), because the unknown payload's
    # inertia enters the estimate as −ΔM q̈ and flips at the switch to braking; with
    # friction alone it helps (1.299 → 1.248).
    law: time_optimal_servo
    kp: [6400.0, 6400.0, 6400.0]   # 1/s²
    kd: [120.0, 120.0, 120.0]      # 1/s
    settle_position_tol_rad: 0.03   # the settle box of the analysis and the benchmark
    settle_velocity_tol_rads: 0.05
    hold_on_start: true
task_planner:
  ros__parameters:
    wall_timeout_s: 60.0
