name: stop_and_go
description: Creeping in traffic at 0.15-2.9 m/s (0.015-0.29 m per frame at 10 Hz), a stop every 8 s on average, the nose dipping when braking.
trajectory: {cruise_speed_mps: 1.5, speed_variation: 0.9, speed_change_interval_s: [1.5, 4.0], mean_stop_interval_s: 8.0, stop_duration_s: [1.0, 4.0], braking_pitch_deg_per_mps2: 0.5}
