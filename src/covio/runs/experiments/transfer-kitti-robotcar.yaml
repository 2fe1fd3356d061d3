# Table 1 across datasets, for users who have KITTI odometry and Oxford RobotCar: KITTI
# sequences, then a RobotCar run (COVIO_ROBOTCAR: one run folder in the layout covio data info
# reads, e.g. .../2014-12-09-13-21-02). Set COVIO_KITTI and COVIO_CHECKPOINT as for
# continual-kitti. Source options would apply to every path, so none are set: the KITTI
# sequences need their IMU speed on disk (sequences/NN/oxts from the raw data, see
# covio.data.kitti_raw.copy_oxts, or an imu.csv); RobotCar brings its INS.
name: transfer-kitti-robotcar
description: transfer matrix over KITTI odometry 04, 05, 06, 07, 10 and one RobotCar run
table: transfer
checkpoint: ${COVIO_CHECKPOINT}
sequences:
  - ${COVIO_KITTI}/sequences/04
  - ${COVIO_KITTI}/sequences/05
  - ${COVIO_KITTI}/sequences/06
  - ${COVIO_KITTI}/sequences/07
  - ${COVIO_KITTI}/sequences/10
  - ${COVIO_ROBOTCAR}
seeds: [0, 1, 2]
lengths_m: [100, 200, 300, 400, 500, 600, 700, 800]
learner: {batch_size: 3, update_cycles: 5}
variants:
  - {name: covio, mode: covio}
