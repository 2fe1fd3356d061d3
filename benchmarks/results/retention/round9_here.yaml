# Issue 25, round 9's baselines on this session's machine (RULE.md "Round 9", amendment of
# 2026-12-24 18:40 UTC, written after round 9's synthetic jobs had run and before any of these):
# the machine changed between sessions (AMD EPYC Zen 2, AVX2, to AMD EPYC family 26, AVX-512),
# round 9's online rows do not reproduce round 4's digits here, so next_run's rows (made on the
# Zen 2) cannot judge it. The same drives and seeds as next.yaml: only-source, no-replay, the
# paper's CoVIO, and round 4's candidate (the mechanism check: its online rows must equal round
# 9's on this machine).
name: retention-round9-here
description: 'seeds 7-11 on the machine of round 9: only-source, no-replay, the paper''s CoVIO and round 4''s candidate, IMU length'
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
  - {name: covio N=25 centred reservoir current 0.75, mode: covio, learner: {current_weight: 0.75, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
  - {name: no-replay, mode: no-replay}
  - {name: covio, mode: covio}
