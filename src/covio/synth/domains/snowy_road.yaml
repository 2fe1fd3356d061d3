name: snowy_road
description: A rural road in snow - bright, low-texture ground, fences, distant hills, tall camera.
camera: {height_m: 1.9, hfov_deg: 70.0}
trajectory: {cruise_speed_mps: 10.0, speed_variation: 0.3, mean_stop_interval_s: 30.0}
road:
  width_m: 6.5
  lane_offset_m: 1.6
  asphalt: {color: [0.32, 0.32, 0.34], color2: [0.5, 0.5, 0.53], variation: 0.35, scale_m: 1.2, octaves: 5}
  marking_color: [0.7, 0.7, 0.72]
  centre_line: dashed
  edge_lines: false
  kerb_width_m: 0.0
  verge_width_m: 2.0
  verge: {color: [0.78, 0.8, 0.85], color2: [0.68, 0.7, 0.76], variation: 0.3, scale_m: 0.6, octaves: 5}
  terrain: {color: [0.85, 0.87, 0.92], color2: [0.72, 0.75, 0.83], variation: 0.35, scale_m: 1.0, octaves: 6}
walls:
  enabled: true
  setback_m: [5.0, 6.5]
  height_m: [1.0, 1.4]
  material: {color: [0.35, 0.22, 0.14], variation: 0.3, scale_m: 0.2, pattern: planks, pattern_color: [0.15, 0.1, 0.06], pattern_size_m: [0.12, 0.3], pattern_period_m: [0.15, 0.35]}
trees:
  per_100m: 4.0
  setback_m: [8.0, 30.0]
  trunk_height_m: [1.0, 2.5]
  crown_radius_m: [1.5, 3.0]
  bark: {color: [0.2, 0.15, 0.1], variation: 0.3, scale_m: 0.1}
  foliage: {color: [0.1, 0.2, 0.12], color2: [0.75, 0.78, 0.82], variation: 0.5, scale_m: 0.35, octaves: 5}
poles:
  spacing_m: 40.0
  offset_m: 1.2
  height_m: 5.0
  radius_m: 0.1
  material: {color: [0.3, 0.2, 0.12], variation: 0.2, scale_m: 0.2}
hills:
  count: 8
  material: {color: [0.75, 0.78, 0.85], color2: [0.35, 0.4, 0.45], variation: 0.3, scale_m: 40.0, octaves: 5}
lighting: {sun_azimuth_deg: 120.0, sun_elevation_deg: 20.0, sun_intensity: 0.8, ambient: 0.55, ambient_color: [0.85, 0.9, 1.0], exposure: 0.9, fog_distance_m: 500.0, fog_color: [0.82, 0.85, 0.9]}
sky: {zenith_color: [0.45, 0.55, 0.75], horizon_color: [0.85, 0.87, 0.9], cloudiness: 0.5}
noise: {image_std: 1.0}
