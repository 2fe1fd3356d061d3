# The paper's Table 5 on the synthetic world: update cycles c per kept frame.
name: update-cycles
description: c in 1, 2, 3, 5, 10 on two synthetic target domains in sequence, 60 frames each
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=1:frames=60
  - synth:forest_road:seed=2:frames=60
seeds: [0, 1, 2]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3}
variants:
  - {name: c=1, learner: {update_cycles: 1}}
  - {name: c=2, learner: {update_cycles: 2}}
  - {name: c=3, learner: {update_cycles: 3}}
  - {name: c=5, learner: {update_cycles: 5}}
  - {name: c=10, learner: {update_cycles: 10}}
