# Issue 25, round 4 (RULE.md "Round 4"), written before any job of it ran: the next round's
# candidate with the current triplet weighted 3/4, on the next round's seeds 7-11 (seen: a
# selection, not a confirmation), every mode with the IMU length.
name: retention-round4
description: 'round 4: N = 25 centred reservoir + current triplet weight 0.75, IMU length, seeds 7-11 (selection)'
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
  - {name: covio N=25 centred reservoir current 0.75, mode: covio, learner: {current_weight: 0.75, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
