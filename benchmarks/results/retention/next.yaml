# Issue 25, the next round (RULE.md, "Next round"), written before any job of it ran:
# the IMU's length for every mode, and the small centred reservoir buffer, on new held-out
# seeds 7-11 (never run before), the same drives as confirm.yaml.
# Amended 2026-12-23 17:16 UTC, before any job ran: 'covio posenet length' dropped for time (see RULE.md).
name: retention-next
description: 'seeds 7-11: night_city then forest_road, 120 frames each; every mode with --pose-length imu; the candidate N = 25 centred reservoir'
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
  - {name: only-source, mode: only-source}
  - {name: no-replay, mode: no-replay}
  - {name: covio, mode: covio}
  - {name: covio N=25 centred reservoir, mode: covio, learner: {replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
