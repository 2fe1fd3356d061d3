# Issue 25, real data: the two shared KITTI excerpts in sequence, then the first again
# (06, a straight street, 51 frames; 01, open highway, 51 frames; 06 once more), the shipped
# model, speed from the ground-truth poses (the excerpts have no IMU), 10-40 m segments.
# Set COVIO_SHARED_DATA to ../shared/data (benchmarks/retention.py does).
name: retention-kitti
description: KITTI 06 excerpt, 01 excerpt, 06 again (51 frames each), the shipped model
table: continual
checkpoint: shipped
sequences:
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt/sequences/06
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt_01/sequences/01
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt/sequences/06
source_format: kitti
source_options: {speed_from_poses: true, nominal_rate_hz: 10}
seeds: [0]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5}
threads: 1
variants:
  - {name: only-source, mode: only-source}
  - {name: no-replay, mode: no-replay}
  - {name: covio, mode: covio}
