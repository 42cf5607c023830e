# The simulated loading station (paper 5.1 and 5.3): the base scenario every run starts from.
# Every field of drake_swing.scenario.Scenario is set here; `--scenario FILE` and
# `--scenario_text YAML` overlay it. Units are in the key names; frames in Drake monogram
# notation: W world (z up, floor at z = 0), P conveyor pivot, B trolley, L load, R robot base,
# C camera (z forward, x right, y down), T the camera's look-at point.
random_seed: 0

simulation:
  time_step_s: 0.001
  duration_s: 10.0
  realtime_rate: 0.0

trolley:
  p_WP: [0.0, 0.55, 1.65]
  joint_damping_N_m_s: 0.0
  load: null
  initial_angles_deg: [4.0, -3.0, 0.0]
  initial_rates_deg_s: [0.0, 0.0, 0.0]

robot:
  p_WR: [0.0, -0.10, 0.50]   # on a 0.5 m pedestal
  yaw_WR_deg: 0.0
  # Cylinder mouth at about (0, 0.30, 1.10), bore axis along +y towards the hooks.
  home_q_deg: [130.6, -52.8, -115.8, -11.4, 49.3, 0.0]
  servo:
    period_s: 0.008
    delay_s: 0.008
    time_constant_s: 0.02
    kp: [20000.0, 20000.0, 10000.0, 500.0, 500.0, 200.0]
    kd: [400.0, 400.0, 200.0, 10.0, 10.0, 4.0]

# Two cameras ~2.2 m from the trolley centre (0, 0.55, 0.95), 55 deg either side of the trolley
# plane's normal, so that swings about both x and y move the bars across the image.
cameras:
  - name: camera_left
    p_WC: [-1.774, -0.692, 1.34]
    p_WT: [0.0, 0.55, 0.95]
    width: 1024
    height: 768
    focal_px: [1100.0, 1100.0]
    principal_point_px: [511.5, 383.5]
  - name: camera_right
    p_WC: [1.774, -0.692, 1.34]
    p_WT: [0.0, 0.55, 0.95]
    width: 1024
    height: 768
    focal_px: [1100.0, 1100.0]
    principal_point_px: [511.5, 383.5]

camera_timing:
  rate_hz: 35.0
  jitter_std_s: 0.002
  latency_mean_s: 0.025
  latency_std_s: 0.004
  drop_probability: 0.01
  noise_std: 2.0
