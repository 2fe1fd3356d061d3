# Issue 25, the buffer at N = 25 (RULE.md, "The buffer"): the three eviction policies with the
# centred similarity (the paper's rule admits 1-3 triplets in 240 frames, so its buffer never
# fills and no policy acts), held-out seeds 2-6, the same drives as confirm.yaml.
name: retention-buffer25
description: N = 25 x diversity / FIFO / reservoir (centred rule), night_city then forest_road, 120 frames each, seeds 2-6
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=11:frames=120
  - synth:forest_road:seed=12:frames=120
seeds: [2, 3, 4, 5, 6]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5, replay: {max_size: 25, similarity_rule: centred}}
threads: 1
variants:
  - {name: diversity N=25, learner: {replay: {policy: diversity}}}
  - {name: fifo N=25, learner: {replay: {policy: fifo}}}
  - {name: reservoir N=25, learner: {replay: {policy: reservoir}}}
