# Issue 25, round 10 (RULE.md "Round 10"), written before any job of it ran: round 8's candidate
# (N = 25 centred reservoir, current weight 3/4, generalizer rate 2e-3) with the deployments as
# experts, each expert the generalizer's weights its deployment hands on (5d4327b), on seeds 7-11
# (seen: a selection), IMU length; judged against round9_here_run (the same machine).
name: retention-round10
description: 'round 10: round 8 + experts (the generalizer''s weights per deployment), IMU length, seeds 7-11 (selection)'
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=11:frames=120
  - synth:forest_road:seed=12:frames=120
seeds: [7, 8, 9, 10, 11]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5, pose_length: imu}
threads: 1
variants:
  - {name: covio N=25 centred reservoir current 0.75 generalizer 2e-3 experts, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, experts: true, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
