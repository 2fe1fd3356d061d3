name: highway
description: Highway at 20-35 m/s (2-3.5 m per frame at 10 Hz), no stops, gentle curves of 600 m radius and more.
trajectory: {cruise_speed_mps: 27.5, speed_variation: 0.27, speed_change_interval_s: [4.0, 10.0], mean_stop_interval_s: 1000000.0, max_curvature_per_m: 0.00167, segment_length_m: [150.0, 400.0], straight_probability: 0.5, braking_pitch_deg_per_mps2: 0.3}
