# The paper's Table 4 on the synthetic world: buffer size N x eviction policy, and the
# diversity buffer without its admission test; and the centred similarity rule.
name: buffer
description: N in 10, 25, 100 x policy, two synthetic target domains in sequence, 60 frames each
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=1:frames=60
  - synth:forest_road:seed=2:frames=60
seeds: [0, 1, 2]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5}
variants:
  - {name: diversity N=10, learner: {replay: {max_size: 10, policy: diversity}}}
  - {name: diversity N=25, learner: {replay: {max_size: 25, policy: diversity}}}
  - {name: diversity N=100, learner: {replay: {max_size: 100, policy: diversity}}}
  - {name: fifo N=10, learner: {replay: {max_size: 10, policy: fifo}}}
  - {name: fifo N=25, learner: {replay: {max_size: 25, policy: fifo}}}
  - {name: fifo N=100, learner: {replay: {max_size: 100, policy: fifo}}}
  - {name: reservoir N=10, learner: {replay: {max_size: 10, policy: reservoir}}}
  - {name: reservoir N=25, learner: {replay: {max_size: 25, policy: reservoir}}}
  - {name: reservoir N=100, learner: {replay: {max_size: 100, policy: reservoir}}}
  - {name: diversity N=25 no test, learner: {replay: {max_size: 25, use_diversity_test: false}}}
  # The alternative similarity (covio.replay: cosine around the running mean of the offers).
  - {name: centred N=25, learner: {replay: {max_size: 25, similarity_rule: centred}}}
  - {name: centred N=100, learner: {replay: {max_size: 100, similarity_rule: centred}}}
