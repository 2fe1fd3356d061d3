# All five synthetic experiments at the smallest size (12 frames per domain, one update cycle,
# 5 and 10 m segments): checks that everything runs end to end; not for numbers. Measured: 72 jobs,
# 662 s with --jobs 2 on the 2-core development machine.
suite: [transfer, continual, batch-size, buffer, update-cycles]
name: smoke
overrides: {frames: 12, learner: {update_cycles: 1}, lengths_m: [5, 10]}
