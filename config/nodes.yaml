# Node parameters (ROS 2 params-file format), used by `bringup` and the launch file.
# tables_file / tasks_file are given on the command line (bringup --tables/--tasks).
sim_plant:
  ros__parameters:
    model_kind: serial_arm
    model_config: pendulum.yaml    # its model section: the URDF (config/robots/pendulum.urdf)
    initial_position: [-1.2]       # at rest at the first start of the task set
    initial_velocity: [0.0]
    publish_period_s: 0.01         # = controller period = the tables' Δt (0.01 s)
    integration_step_s: 0.001
    command_timeout_s: 0.1
    lockstep_timeout_s: 1.0
cell_controller:
  ros__parameters:
    controller_period_s: 0.01
    policy: generalized            # or nominal (the paper's simple cell mapping schedules)
    state_timeout_s: 0.5
    on_lost: hold                  # a lost move: fine motion holds back inside the swath
                                   # (PD plus gravity cannot swing the pendulum up itself)
fine_motion:
  ros__parameters:
    kp: [100.0]                    # overdamped: brakes the arrival velocity in 1–2 periods
    kd: [100.0]
    settle_position_tol_rad: 0.03
    settle_velocity_tol_rads: 0.05
    hold_on_start: true
task_planner:
  ros__parameters:
    wall_timeout_s: 60.0
