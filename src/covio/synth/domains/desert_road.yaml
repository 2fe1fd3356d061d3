name: desert_road
description: A straight-ish desert highway - sand, rocks, sparse poles, hills, harsh sun, wide FOV.
camera: {height_m: 1.7, hfov_deg: 95.0}
trajectory: {cruise_speed_mps: 13.0, speed_variation: 0.2, mean_stop_interval_s: 45.0, max_curvature_per_m: 0.015, straight_probability: 0.5}
road:
  width_m: 8.0
  lane_offset_m: 2.0
  asphalt: {color: [0.25, 0.23, 0.21], color2: [0.33, 0.3, 0.26], variation: 0.35, scale_m: 0.7, octaves: 5}
  marking_color: [0.9, 0.8, 0.3]
  centre_line: solid
  kerb_width_m: 0.0
  verge_width_m: 3.0
  verge: {color: [0.7, 0.55, 0.35], color2: [0.6, 0.45, 0.28], variation: 0.6, scale_m: 0.4, octaves: 5}
  terrain: {color: [0.78, 0.62, 0.4], color2: [0.62, 0.47, 0.3], variation: 0.7, scale_m: 0.8, octaves: 6}
boulders:
  per_100m: 10.0
  setback_m: [5.0, 30.0]
  radius_m: [0.3, 1.8]
  material: {color: [0.5, 0.35, 0.25], variation: 0.4, scale_m: 0.2}
poles:
  spacing_m: 50.0
  offset_m: 2.0
  height_m: 6.0
  material: {color: [0.35, 0.27, 0.2], variation: 0.2, scale_m: 0.2}
hills:
  count: 10
  material: {color: [0.7, 0.5, 0.35], color2: [0.5, 0.35, 0.25], variation: 0.35, scale_m: 30.0, octaves: 5}
lighting: {sun_azimuth_deg: 10.0, sun_elevation_deg: 65.0, sun_intensity: 1.3, ambient: 0.35, ambient_color: [1.0, 0.95, 0.85], exposure: 1.0, fog_distance_m: 1500.0, fog_color: [0.85, 0.8, 0.7]}
sky: {zenith_color: [0.25, 0.45, 0.8], horizon_color: [0.85, 0.8, 0.7], cloudiness: 0.05}
noise: {image_std: 1.0}
