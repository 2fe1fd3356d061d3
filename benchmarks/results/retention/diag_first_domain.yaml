# Issue 25, a diagnostic after round 9 (RULE.md "A diagnostic: forgetting against the frozen
# first-domain model"), written before any job of it ran; it decides nothing. The paper's CoVIO
# and no-replay with experts: true, which changes no online row, so their after-all model is
# each learner's own weights at night_city's end, and after all (round9_here_run) minus this is
# what forest_road cost them, frozen against frozen. Seeds 7-11, the machine of rounds 9-10.
name: retention-diag-first-domain
description: 'diagnostic: no-replay and the paper''s CoVIO with experts (each frozen at night_city''s end), IMU length, seeds 7-11'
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
  - {name: covio experts, mode: covio, learner: {experts: true}}
  - {name: no-replay experts, mode: no-replay, learner: {experts: true}}
