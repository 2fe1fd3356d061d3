# Table 1 on real data, for users who have KITTI odometry (and, as a second domain, Oxford
# RobotCar in a layout covio data info reads: add its path to the sequences). Set COVIO_KITTI
# and COVIO_CHECKPOINT as for continual-kitti.
name: transfer-kitti
description: transfer matrix over KITTI odometry 04, 05, 06, 07, 10
table: transfer
checkpoint: ${COVIO_CHECKPOINT}
sequences:
  - ${COVIO_KITTI}/sequences/04
  - ${COVIO_KITTI}/sequences/05
  - ${COVIO_KITTI}/sequences/06
  - ${COVIO_KITTI}/sequences/07
  - ${COVIO_KITTI}/sequences/10
source_format: kitti
source_options: {speed_from_poses: true}
seeds: [0, 1, 2]
lengths_m: [100, 200, 300, 400, 500, 600, 700, 800]
learner: {batch_size: 3, update_cycles: 5}
variants:
  - {name: covio, mode: covio}
