# PUMA 560 task set (joints 1–3: waist, shoulder, elbow; standard-DH angles in rad).
#
# Four named rest configurations and the twelve rest-to-rest moves between them (every ordered
# pair). Each joint takes four values spaced 0.4 rad apart, one per configuration, so every
# joint of every move travels 0.4, 0.8 or 1.2 rad: inside move_range_rad, which the loader
# checks joint by joint, as it checks every configuration against the model's joint limits
# (±160°, −45°…225°, −225°…45°). Angles: q2 = 0 is the upper arm horizontal, q3 = −π/2 the
# forearm in line with it (Corke's qs), q3 = 0 the L-shape (qz).
#
# The moves are listed as one closed tour (an Eulerian circuit of the complete directed graph
# on the four configurations): each starts where the previous one ended, so a planner can run
# them back to back from the first move's start. Task names are "<from>_to_<to>".
move_range_rad: [0.3, 1.5]     # every joint of every move travels between these (rad)
configurations:                # name: [q1, q2, q3] (rad)
  ready_centre: [-0.2, 1.0, -1.2]    # (−11.5°, 57.3°, −68.8°) upper arm raised, forearm forward
  pick_left: [0.6, 0.6, -0.4]        # (34.4°, 34.4°, −22.9°) reaching low to the left
  place_right: [-0.6, 0.2, -0.8]     # (−34.4°, 11.5°, −45.8°) reaching out to the right
  inspect_high: [0.2, 1.4, -1.6]     # (11.5°, 80.2°, −91.7°) arm raised, nearly stretched
moves:                         # [from, to], in tour order
  - [ready_centre, pick_left]
  - [pick_left, place_right]
  - [place_right, inspect_high]
  - [inspect_high, ready_centre]
  - [ready_centre, place_right]
  - [place_right, ready_centre]
  - [ready_centre, inspect_high]
  - [inspect_high, pick_left]
  - [pick_left, inspect_high]
  - [inspect_high, place_right]
  - [place_right, pick_left]
  - [pick_left, ready_centre]
# Read by task_planner (which runs the moves as one tour, from the first move's start):
joints: [puma_joint_1, puma_joint_2, puma_joint_3]
timeout_s: 3.0                 # per move, plant time: arrival and settling
settle: true
