# A second PUMA 560 task set (joints 1–3, standard-DH angles in rad), for checking that the
# method and the compile configuration are not tuned to the shipped set
# (config/puma560_tasks.yaml):
#   compile_tables --config config/puma560.yaml --tasks config/puma560_tasks_second.yaml \
#       --out-dir build/puma_second
#   benchmark --only puma --puma-tables build/puma_second/puma560_tables.npz \
#       --puma-tasks config/puma560_tasks_second.yaml
# Four other rest configurations, chosen away from the shipped ones (waist from −0.5 to 0.9,
# the shoulder from 0 to 1.3, the elbow from −1.7 to −0.2), and the twelve moves between them
# as one closed tour; every joint of every move travels 0.4–1.4 rad.
move_range_rad: [0.3, 1.5]
configurations:
  front_low: [0.0, 0.5, -0.9]      # (0°, 28.6°, −51.6°)
  left_out: [0.9, 0.9, -0.2]       # (51.6°, 51.6°, −11.5°) turned left, near the L-shape
  right_down: [-0.5, 0.0, -1.3]    # (−28.6°, 0°, −74.5°) turned right, upper arm horizontal
  high_folded: [0.4, 1.3, -1.7]    # (22.9°, 74.5°, −97.4°) arm raised, forearm past in line
moves:
  - [front_low, left_out]
  - [left_out, right_down]
  - [right_down, high_folded]
  - [high_folded, front_low]
  - [front_low, right_down]
  - [right_down, front_low]
  - [front_low, high_folded]
  - [high_folded, left_out]
  - [left_out, high_folded]
  - [high_folded, right_down]
  - [right_down, left_out]
  - [left_out, front_low]
