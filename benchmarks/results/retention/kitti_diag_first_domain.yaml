# Issue 25, the diagnostic of RULE.md "A diagnostic: forgetting against the frozen first-domain
# model" on real images, written before it ran; it decides nothing: KITTI 06 then 01, the
# paper's CoVIO with and without experts (with them, 06 after all is its own weights frozen at
# 06's end), only-source beside; IMU length, speed from the poses. Set COVIO_SHARED_DATA.
name: retention-kitti-diag-first-domain
description: 'diagnostic on KITTI 06 then 01: the paper''s CoVIO frozen at 06''s end (experts) and after both'
table: continual
checkpoint: shipped
sequences:
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt/sequences/06
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt_01/sequences/01
source_format: kitti
source_options: {speed_from_poses: true, nominal_rate_hz: 10}
seeds: [0]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5, pose_length: imu}
threads: 1
variants:
  - {name: only-source, mode: only-source}
  - {name: covio, mode: covio}
  - {name: covio experts, mode: covio, learner: {experts: true}}
