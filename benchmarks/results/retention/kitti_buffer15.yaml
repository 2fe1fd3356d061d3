# Issue 25, round 15 (RULE.md "Round 15"), written before it ran: the three eviction policies
# under the commands' default learner with its expert bank off, on the two shared KITTI excerpts
# in sequence (06, then 01; 06 read again frozen after both), IMU length (speed from the
# ground-truth poses), learner seeds 0-2. Set COVIO_SHARED_DATA to ../shared/data.
name: retention-kitti-buffer15
description: 'round 15 on real drives: KITTI 06 then 01 (51 frames each), N = 25 x diversity / FIFO / reservoir under the default learner without experts, IMU length, learner seeds 0-2'
table: continual
checkpoint: shipped
sequences:
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt/sequences/06
  - ${COVIO_SHARED_DATA}/kitti_odometry_excerpt_01/sequences/01
source_format: kitti
source_options: {speed_from_poses: true, nominal_rate_hz: 10}
seeds: [0, 1, 2]
lengths_m: [10, 20, 30, 40]
learner: {batch_size: 3, update_cycles: 5, pose_length: imu}
threads: 1
variants:
  - {name: only-source, mode: only-source}
  - {name: diversity N=25, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, replay: {max_size: 25, similarity_rule: centred, policy: diversity}}}
  - {name: fifo N=25, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, replay: {max_size: 25, similarity_rule: centred, policy: fifo}}}
  - {name: reservoir N=25, mode: covio, learner: {current_weight: 0.75, generalizer_rate: 0.002, replay: {max_size: 25, similarity_rule: centred, policy: reservoir}}}
