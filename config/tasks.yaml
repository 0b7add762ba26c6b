# The default task set: from every start to every target of the compile task (at rest),
# returning to the start in between. The plant starts at rest at the first start.
joints: [pendulum_joint]
timeout_s: 4.0          # per task, plant time: arrival and settling
settle: true
tasks:
  - {name: start_1_to_target_1, position: [0.3]}
  - {name: back_to_start_1, position: [-1.2]}
  - {name: start_1_to_target_2, position: [0.6]}
  - {name: back_to_start_1, position: [-1.2]}
  - {name: start_1_to_target_3, position: [0.9]}
  - {name: back_to_start_1, position: [-1.2]}
  - {name: start_1_to_target_4, position: [1.2]}
  - {name: back_to_start_2, position: [-0.9]}
  - {name: start_2_to_target_1, position: [0.3]}
  - {name: back_to_start_2, position: [-0.9]}
  - {name: start_2_to_target_2, position: [0.6]}
  - {name: back_to_start_2, position: [-0.9]}
  - {name: start_2_to_target_3, position: [0.9]}
  - {name: back_to_start_2, position: [-0.9]}
  - {name: start_2_to_target_4, position: [1.2]}
  - {name: back_to_start_3, position: [-0.6]}
  - {name: start_3_to_target_1, position: [0.3]}
  - {name: back_to_start_3, position: [-0.6]}
  - {name: start_3_to_target_2, position: [0.6]}
  - {name: back_to_start_3, position: [-0.6]}
  - {name: start_3_to_target_3, position: [0.9]}
  - {name: back_to_start_3, position: [-0.6]}
  - {name: start_3_to_target_4, position: [1.2]}
  - {name: back_to_start_4, position: [-0.3]}
  - {name: start_4_to_target_1, position: [0.3]}
  - {name: back_to_start_4, position: [-0.3]}
  - {name: start_4_to_target_2, position: [0.6]}
  - {name: back_to_start_4, position: [-0.3]}
  - {name: start_4_to_target_3, position: [0.9]}
  - {name: back_to_start_4, position: [-0.3]}
  - {name: start_4_to_target_4, position: [1.2]}
