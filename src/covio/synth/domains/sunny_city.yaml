name: sunny_city
description: A sunny city street lined with buildings, poles and a few trees; KITTI-like camera.
camera: {height_m: 1.65, hfov_deg: 82.0}
trajectory: {cruise_speed_mps: 8.0, speed_variation: 0.35, mean_stop_interval_s: 22.0}
road:
  width_m: 7.5
  lane_offset_m: 1.9
  asphalt: {color: [0.16, 0.16, 0.17], color2: [0.22, 0.21, 0.2], variation: 0.35, scale_m: 0.6, octaves: 5}
  marking_color: [0.85, 0.85, 0.8]
  kerb: {color: [0.55, 0.55, 0.53], variation: 0.2, scale_m: 0.3}
  verge_width_m: 2.5
  verge: {color: [0.45, 0.43, 0.4], color2: [0.38, 0.36, 0.34], variation: 0.3, scale_m: 0.4, pattern: planks, pattern_size_m: [0.6, 0.6], pattern_period_m: [0.62, 0.62], pattern_color: [0.3, 0.3, 0.3]}
  terrain: {color: [0.4, 0.38, 0.35], variation: 0.3, scale_m: 1.0}
buildings:
  enabled: true
  setback_m: [7.5, 10.0]
  height_m: [7.0, 22.0]
  materials:
    - {color: [0.62, 0.5, 0.38], variation: 0.25, scale_m: 0.8, pattern: windows, pattern_color: [0.08, 0.1, 0.14]}
    - {color: [0.75, 0.72, 0.66], variation: 0.2, scale_m: 1.0, pattern: windows, pattern_color: [0.1, 0.12, 0.16], pattern_size_m: [1.0, 1.6], pattern_period_m: [2.5, 3.3]}
    - {color: [0.55, 0.25, 0.18], variation: 0.3, scale_m: 0.3, pattern: bricks, pattern_color: [0.35, 0.33, 0.3], pattern_size_m: [0.24, 0.08], pattern_period_m: [0.26, 0.1]}
    - {color: [0.5, 0.55, 0.6], variation: 0.2, scale_m: 1.2, pattern: windows, pattern_color: [0.12, 0.16, 0.22], pattern_size_m: [1.6, 1.8], pattern_period_m: [2.0, 3.0]}
trees:
  per_100m: 3.0
  setback_m: [5.5, 6.5]
  bark: {color: [0.3, 0.22, 0.15], variation: 0.3, scale_m: 0.1}
  foliage: {color: [0.15, 0.35, 0.1], color2: [0.25, 0.42, 0.12], variation: 0.5, scale_m: 0.3, octaves: 5}
poles:
  spacing_m: 25.0
  material: {color: [0.45, 0.45, 0.47], variation: 0.1, scale_m: 0.2}
lighting: {sun_azimuth_deg: 40.0, sun_elevation_deg: 50.0, sun_intensity: 1.1, ambient: 0.45, exposure: 1.0, fog_distance_m: 600.0}
sky: {zenith_color: [0.18, 0.38, 0.85], horizon_color: [0.65, 0.78, 0.95], cloudiness: 0.25}
noise: {image_std: 1.0}
