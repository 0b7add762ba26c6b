# A third PUMA 560 task set (joints 1–3, standard-DH angles in rad): long, coupled moves, where
# the straight joint-space line costs time. Run it as the second set is run:
#   compile_tables --config config/puma560.yaml --tasks config/puma560_tasks_long.yaml \
#       --out-dir build/puma_long
#   benchmark --only puma --puma-tables build/puma_long/puma560_tables.npz \
#       --puma-tasks config/puma560_tasks_long.yaml
# Four rest configurations, shared with neither shipped set, each ≥ 0.25 rad inside the joint
# limits: two with the arm low and forward, turned right and left, and two with the upper arm
# leaning back past the vertical, turned right and far left. Every move has a joint travelling
# 2.6–3.8 rad, mostly the waist together with the shoulder or elbow. The straight line is far
# from the minimum-time path on these moves, so a path-constrained planner is slow. TOPP-RA on
# the straight line (JointTorqueConstraint on the model's inverse dynamics, 400 grid intervals,
# no margin) over T* of the project's minimum-time OCP (cell_tables.arm.ocp, N = 40, all 12
# converged): 1.104–1.264, median 1.160; T* 0.52–0.67 s.
#   right_bent_low ↔ left_stretched 1.190, ↔ right_over_back 1.104, ↔ far_left_over_back 1.161;
#   left_stretched ↔ right_over_back 1.160, ↔ far_left_over_back 1.129;
#   right_over_back ↔ far_left_over_back 1.264 (the model is frictionless: a move and its
#   return have the same T* and TOPP-RA time).
# The optimum is fast (|q̇| up to 13.6, 11.5, 15.4 rad/s on joints 1–3). On the moves between the
# low and the leaning-back configurations (right_bent_low ↔ right_over_back, left_stretched ↔
# either leaning-back one) it swings the elbow to a joint limit (+45° or −225°); the other six
# moves stay ≥ 0.39 rad inside the limits.
#
# The moves are listed as one closed tour of every ordered pair, as in the shipped set. Task
# names are "<from>_to_<to>".
move_range_rad: [0.0, 4.0]     # joint 2 of the two over-the-back moves does not move; the longest
                               # travel is joint 1's 3.8 rad
configurations:
  right_bent_low: [-1.4, 0.1, -0.3]       # (−80.2°, 5.7°, −17.2°) turned right, upper arm level, near the L-shape
  left_stretched: [1.5, -0.2, -1.8]       # (85.9°, −11.5°, −103.1°) turned left, arm nearly stretched
  right_over_back: [-1.6, 2.7, -1.1]      # (−91.7°, 154.7°, −63.0°) turned right, upper arm leaning back
  far_left_over_back: [2.2, 2.7, -2.1]    # (126.1°, 154.7°, −120.3°) turned far left, arm leaning back
moves:                         # [from, to], in tour order
  - [right_bent_low, left_stretched]
  - [left_stretched, right_over_back]
  - [right_over_back, far_left_over_back]
  - [far_left_over_back, right_bent_low]
  - [right_bent_low, right_over_back]
  - [right_over_back, right_bent_low]
  - [right_bent_low, far_left_over_back]
  - [far_left_over_back, left_stretched]
  - [left_stretched, far_left_over_back]
  - [far_left_over_back, right_over_back]
  - [right_over_back, left_stretched]
  - [left_stretched, right_bent_low]
# Read by task_planner (which runs the moves as one tour, from the first move's start):
joints: [puma_joint_1, puma_joint_2, puma_joint_3]
timeout_s: 4.0                 # per move, plant time: arrival and settling (T* up to 0.67 s)
settle: true
