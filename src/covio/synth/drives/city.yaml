name: city
description: City driving at 5-15 m/s (0.5-1.5 m per frame at 10 Hz), curves down to 30 m radius, a stop every 20 s on average.
trajectory: {cruise_speed_mps: 10.0, speed_variation: 0.5, speed_change_interval_s: [2.0, 6.0], mean_stop_interval_s: 20.0, max_curvature_per_m: 0.033, braking_pitch_deg_per_mps2: 0.5}
