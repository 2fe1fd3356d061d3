name: u_turn
description: U-turns at 6-10 m radius every 40-80 m, slowing to keep the lateral acceleration under 2 m/s^2, 5-10 m/s between them.
trajectory: {cruise_speed_mps: 7.5, speed_variation: 0.3, speed_change_interval_s: [2.0, 6.0], mean_stop_interval_s: 40.0, turn_radius_m: [6.0, 10.0], turn_angle_deg: 180.0, turn_interval_m: [40.0, 80.0], max_heading_deg: 180.0, curvature_smoothing_m: 1.0, max_lateral_accel_mps2: 2.0, braking_pitch_deg_per_mps2: 0.5}
