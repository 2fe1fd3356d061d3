# Issue 25, step 2 (confirming on held-out seeds 2-6, never used to choose); written from
# select.yaml, select2.yaml and the selection verdict (RULE.md).
name: retention-confirm
description: 'held-out seeds 2-6: night_city then forest_road, 120 frames each; the paper''s CoVIO'
table: continual
checkpoint: shipped
sequences:
- synth:night_city:seed=11:frames=120
- synth:forest_road:seed=12:frames=120
seeds:
- 2
- 3
- 4
- 5
- 6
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
- name: covio
  mode: covio
