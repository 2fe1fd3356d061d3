# Table 2 on real data, for users who have KITTI odometry: set COVIO_KITTI to the dataset root
# (holding sequences/ and poses/) and COVIO_CHECKPOINT to the source model (the paper starts
# from a Cityscapes-pretrained one). Speed comes from the ground-truth poses here; with the
# raw OXTS (the paper's IMU speed) add raw_root: ${COVIO_KITTI_RAW} to source_options.
name: continual-kitti
description: KITTI odometry 04, 05, 06, 07, 10 in sequence (full length), 10-50 m segments
table: continual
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
  - {name: only-source, mode: only-source}
  - {name: no-replay, mode: no-replay}
  - {name: covio, mode: covio}
