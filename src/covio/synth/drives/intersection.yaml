name: intersection
description: City blocks with 90-degree turns at 4-10 m radius every 25-60 m, slowing to keep the lateral acceleration under 2 m/s^2 (about 3-4.5 m/s in the turns), 5-11 m/s between them.
trajectory: {cruise_speed_mps: 8.0, speed_variation: 0.35, speed_change_interval_s: [2.0, 6.0], mean_stop_interval_s: 30.0, turn_radius_m: [4.0, 10.0], turn_angle_deg: 90.0, turn_interval_m: [25.0, 60.0], max_heading_deg: 90.0, curvature_smoothing_m: 1.0, max_lateral_accel_mps2: 2.0, braking_pitch_deg_per_mps2: 0.5}
