name: forest_road
description: A narrow country road through a forest, overcast, with boulders and a low camera.
camera: {height_m: 1.4, hfov_deg: 88.0}
trajectory: {cruise_speed_mps: 11.0, speed_variation: 0.25, mean_stop_interval_s: 40.0, max_curvature_per_m: 0.025}
road:
  width_m: 5.5
  lane_offset_m: 1.3
  asphalt: {color: [0.2, 0.2, 0.19], color2: [0.26, 0.25, 0.22], variation: 0.4, scale_m: 0.8, octaves: 5}
  marking_color: [0.75, 0.75, 0.7]
  centre_line: none
  kerb_width_m: 0.0
  verge_width_m: 2.5
  verge: {color: [0.25, 0.32, 0.12], color2: [0.35, 0.3, 0.15], variation: 0.45, scale_m: 0.4, octaves: 5}
  terrain: {color: [0.18, 0.22, 0.1], color2: [0.28, 0.22, 0.14], variation: 0.5, scale_m: 0.8, octaves: 5}
trees:
  per_100m: 28.0
  setback_m: [4.5, 25.0]
  trunk_height_m: [2.0, 5.0]
  trunk_radius_m: [0.2, 0.45]
  crown_radius_m: [2.0, 4.5]
  bark: {color: [0.22, 0.16, 0.11], variation: 0.35, scale_m: 0.08, octaves: 4}
  foliage: {color: [0.08, 0.22, 0.06], color2: [0.16, 0.3, 0.08], variation: 0.55, scale_m: 0.25, octaves: 5}
boulders:
  per_100m: 6.0
  setback_m: [4.0, 12.0]
  material: {color: [0.42, 0.4, 0.37], variation: 0.4, scale_m: 0.15}
lighting: {sun_azimuth_deg: -60.0, sun_elevation_deg: 30.0, sun_intensity: 0.5, ambient: 0.6, ambient_color: [0.85, 0.9, 0.95], exposure: 1.1, fog_distance_m: 180.0, fog_color: [0.6, 0.63, 0.65]}
sky: {zenith_color: [0.55, 0.58, 0.62], horizon_color: [0.7, 0.72, 0.74], cloud_color: [0.82, 0.83, 0.85], cloudiness: 0.8}
noise: {image_std: 1.5}
