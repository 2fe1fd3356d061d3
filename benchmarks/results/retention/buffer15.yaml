# Issue 25, round 15 (RULE.md "Round 15"), written before it ran: the three eviction policies
# under the commands' default learner with its expert bank off (so that the buffer, not a stored
# expert, is what keeps night_city), night_city then forest_road, 120 frames each, fresh held-out
# seeds 27-31 (five: issue 25 asks for at least five; buffer25.yaml finished four).
name: retention-buffer15
description: 'round 15: N = 25 x diversity / FIFO / reservoir under the default learner without experts (centred, current weight 0.75, generalizer 2e-3, IMU length), night_city then forest_road, 120 frames each, seeds 27-31'
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=11:frames=120
  - synth:forest_road:seed=12:frames=120
seeds: [27, 28, 29, 30, 31]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5, pose_length: imu}
threads: 1
variants:
  - {name: only-source, mode: only-source}
  - {name: diversity N=25, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, replay: {max_size: 25, similarity_rule: centred, policy: diversity}}}
  - {name: fifo N=25, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, replay: {max_size: 25, similarity_rule: centred, policy: fifo}}}
  - {name: reservoir N=25, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
