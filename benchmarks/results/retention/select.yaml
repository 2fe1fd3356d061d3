# Issue 25, step 1 (choosing): night_city then forest_road, 120 frames each, selection seeds
# 0 and 1 (rendering seeds 11/12 and 111/112). The rule is in RULE.md, written before the run.
name: retention-select
description: choosing a consolidation against forgetting, 2 domains x 120 frames, seeds 0 1
table: continual
checkpoint: shipped
sequences:
  - synth:night_city:seed=11:frames=120
  - synth:forest_road:seed=12:frames=120
seeds: [0, 1]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5}
threads: 1
variants:
  - {name: only-source, mode: only-source}
  - {name: no-replay, mode: no-replay}
  - {name: covio, mode: covio}
  - {name: covio centred, learner: {replay: {similarity_rule: centred}}}
  - {name: covio decay 1e-3, learner: {source_decay: 0.001}}
