name: retention-kitti
description: KITTI 06 excerpt, 01 excerpt, 06 again (51 frames each), the shipped model
table: continual
checkpoint: shipped
sequences:
- ${COVIO_SHARED_DATA}/kitti_odometry_excerpt/sequences/06
- ${COVIO_SHARED_DATA}/kitti_odometry_excerpt_01/sequences/01
- ${COVIO_SHARED_DATA}/kitti_odometry_excerpt/sequences/06
source_format: kitti
source_options:
  speed_from_poses: true
  nominal_rate_hz: 10
seeds:
- 0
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
