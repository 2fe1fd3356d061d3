# Issue 25, round 9 (RULE.md "Round 9"), written before any job of it ran: round 4's candidate
# (N = 25 centred reservoir, current triplet weight 3/4, no generalizer) with the deployments as
# experts (experts: true), on the next round's seeds 7-11 (seen: a selection), IMU length.
name: retention-round9
description: 'round 9: N = 25 centred reservoir + current weight 0.75 + experts, IMU length, seeds 7-11 (selection)'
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
  - {name: covio N=25 centred reservoir current 0.75 experts, mode: covio, learner: {current_weight: 0.75, experts: true, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
