name: night_city
description: A city at night - dark exposure, sodium street lamps, lit windows, a wider road.
camera: {height_m: 1.55, hfov_deg: 76.0}
trajectory: {cruise_speed_mps: 7.0, speed_variation: 0.3, mean_stop_interval_s: 18.0}
road:
  width_m: 9.0
  lane_offset_m: 2.3
  asphalt: {color: [0.12, 0.12, 0.13], color2: [0.18, 0.17, 0.17], variation: 0.4, scale_m: 0.5, octaves: 5}
  marking_color: [0.9, 0.85, 0.5]
  centre_line: solid
  kerb: {color: [0.5, 0.5, 0.5], variation: 0.2, scale_m: 0.3}
  verge_width_m: 3.0
  verge: {color: [0.35, 0.33, 0.32], variation: 0.3, scale_m: 0.35, pattern: planks, pattern_size_m: [0.45, 0.45], pattern_period_m: [0.5, 0.5], pattern_color: [0.22, 0.22, 0.22]}
  terrain: {color: [0.3, 0.3, 0.3], variation: 0.3, scale_m: 1.0}
buildings:
  enabled: true
  setback_m: [9.0, 12.0]
  height_m: [10.0, 30.0]
  gap_probability: 0.15
  materials:
    - {color: [0.4, 0.4, 0.45], variation: 0.25, scale_m: 1.0, pattern: windows, pattern_color: [0.03, 0.03, 0.05], emissive_probability: 0.35, emissive_color: [1.4, 1.1, 0.6]}
    - {color: [0.5, 0.45, 0.4], variation: 0.25, scale_m: 0.6, pattern: windows, pattern_color: [0.04, 0.04, 0.05], pattern_size_m: [1.4, 1.4], pattern_period_m: [2.2, 3.0], emissive_probability: 0.25, emissive_color: [1.2, 1.2, 1.3]}
poles:
  spacing_m: 18.0
  offset_m: 1.0
  height_m: 8.0
  material: {color: [0.35, 0.35, 0.38], variation: 0.1, scale_m: 0.2}
  lamp_intensity: 9.0
  lamp_color: [1.0, 0.62, 0.28]
lighting: {sun_intensity: 0.0, ambient: 0.06, ambient_color: [0.5, 0.55, 0.8], exposure: 1.15, fog_distance_m: 250.0, fog_color: [0.04, 0.04, 0.07]}
sky: {zenith_color: [0.01, 0.01, 0.03], horizon_color: [0.08, 0.06, 0.08], cloud_color: [0.12, 0.09, 0.1], cloudiness: 0.4}
noise: {image_std: 3.0}
