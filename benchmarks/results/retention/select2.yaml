# Issue 25, step 1, round 2 (RULE.md): the same drives and seeds as select.yaml.
name: retention-select2
description: 'round 2 of choosing: the current triplet weighted 1/2, 2 domains x 120 frames, seeds 0 1'
table: continual
checkpoint: shipped
sequences:
- synth:night_city:seed=11:frames=120
- synth:forest_road:seed=12:frames=120
seeds:
- 0
- 1
lengths_m:
- 10
- 20
- 30
- 40
learner:
  batch_size: 3
  update_cycles: 5
threads: 1
variants:
- name: only-source
  mode: only-source
- name: no-replay
  mode: no-replay
- name: covio current 0.5
  learner:
    current_weight: 0.5
- name: covio centred current 0.5
  learner:
    current_weight: 0.5
    replay:
      similarity_rule: centred
