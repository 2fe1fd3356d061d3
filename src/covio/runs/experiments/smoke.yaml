# All five synthetic experiments at the smallest size (10 frames per domain, one update cycle,
# 2.5 and 5 m segments): checks that everything runs end to end; not for numbers. The suite's
# 72 jobs share one pool of processes. Measured: see the README ("The paper's experiments").
suite: [transfer, continual, batch-size, buffer, update-cycles]
name: smoke
overrides: {frames: 10, learner: {update_cycles: 1}, lengths_m: [2.5, 5]}
