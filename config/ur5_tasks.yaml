# UR5 task set (example-robot-data's UR5: joints 1–3, shoulder pan, shoulder lift, elbow; the
# wrist locked at UR's home pose; angles in rad, UR's convention: q2 = −π/2 the upper arm
# vertical, q3 = 0 the forearm in line with it).
#
# Four named rest configurations and the twelve rest-to-rest moves between them (every ordered
# pair), as one closed tour. Each joint takes four values spaced 0.5 rad apart, one per
# configuration, so every joint of every move travels 0.5, 1.0 or 1.5 rad. With 150 N·m on
# light links (rest accelerations of 40–1000 rad/s²) every joint reaches its 3.15 rad/s limit
# within ~0.05 rad: the velocity limit binds on every move, and each move is mostly a cruise
# at the limit (T* ≈ the longest travel / 3.15 rad/s + a few ms). All configurations are
# inside the joint limits (±2π, ±2π, ±π), which the loader checks.
move_range_rad: [0.3, 1.6]     # every joint of every move travels between these (rad)
configurations:                # name: [q1, q2, q3] (rad)
  ready_up: [-0.25, -1.6, 1.3]       # upper arm near vertical, forearm bent forward
  pick_left: [0.75, -1.1, 1.8]       # leaning forward to the left, elbow folded
  place_right: [-0.75, -0.6, 0.8]    # reaching out low to the right
  inspect_high: [0.25, -2.1, 0.3]    # leaning back, arm nearly stretched upwards
moves:                         # [from, to], in tour order
  - [ready_up, pick_left]
  - [pick_left, place_right]
  - [place_right, inspect_high]
  - [inspect_high, ready_up]
  - [ready_up, place_right]
  - [place_right, ready_up]
  - [ready_up, inspect_high]
  - [inspect_high, pick_left]
  - [pick_left, inspect_high]
  - [inspect_high, place_right]
  - [place_right, pick_left]
  - [pick_left, ready_up]
# Read by task_planner (which runs the moves as one tour, from the first move's start):
joints: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint]
timeout_s: 3.0                 # per move, plant time: arrival and settling
settle: true
