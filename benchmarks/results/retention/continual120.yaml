# Issue 25, item 1: the built-in `continual` spec (night_city -> forest_road -> snowy_road, the
# paper's Table 2) at 120 frames per domain and five seeds with the shipped model: its three rows
# (the paper's learner, PoseNet's length) as `covio experiment continual --frames 120 --seeds 0 1
# 2 3 4` gives them, and beside them the commands' default learner (covio.online.defaults, IMU
# length) and only-source with the IMU length, so that those two compare like with like. A
# measurement, choosing nothing (snowy_road is a domain no retention round has used).
name: retention-continual120
description: "the built-in continual spec at 120 frames, seeds 0-4, plus the commands' default learner and only-source with the IMU length"
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=1:frames=120
  - synth:forest_road:seed=2:frames=120
  - synth:snowy_road:seed=3:frames=120
seeds: [0, 1, 2, 3, 4]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5}
threads: 1
variants:
  - {name: only-source, mode: only-source}
  - {name: only-source imu length, mode: only-source, learner: {pose_length: imu}}
  - {name: the default learner, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, experts: true, resume_experts: true, pose_length: imu, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
  - {name: no-replay, mode: no-replay}
  - {name: covio, mode: covio}
