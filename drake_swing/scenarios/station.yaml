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

# The particle-filter estimator (drake_swing.estimator, paper sections 2-3).
estimator:
  num_particles: 1000
  score: marginal                   # the O(N^2) score of eq. 10 ("path": O(N))
  resample_threshold: 0.5
  rk4_substeps: 4
  rate_noise_deg_s: [1.0, 1.0, 0.3] # rate std per 1/35 s frame (white acceleration noise)
  prior_angles_std_deg: [10.0, 10.0, 3.0]
  prior_rates_std_deg_s: [10.0, 10.0, 3.0]
  init_rounds: 6
  theta_initial: [0.0, 0.0, 0.70]   # theta1 deg, theta2 deg, theta3 m
  gain: [1.0e-4, 1.0e-4, 1.0e-2]    # diagonal of Gamma, eq. 7-8
  gain_decay: 0.0                   # Gamma_k = Gamma k^-decay; 0 is the paper's constant gain
  # theta3 is bounded by the trolley's size (pivot to bottom bar: 1.2 m); at rest it is not
  # identifiable and would drift (paper 5.3), slowing theta1, theta2.
  theta_min: [-20.0, -20.0, 0.3]
  theta_max: [20.0, 20.0, 1.3]
  cutoff_s: 10.0
  lambda_px: 5.0
  samples_per_segment: 8
  sides: 2
  temperature: 100.0                # grey levels^2, chosen on replayed rendered frames
  contrast_cap_grey: 150.0
  blur_px: 3
  camera_file: ""                   # the calibration; "" uses the ideal scenario cameras
  camera_errors: []                 # [{camera: NAME, p_error_m: [x, y, z], rpy_error_deg: [r, p, y]}]

# The robot-rate blocks of Figure 3.
control:
  # servo delay 8 ms + lag 20 ms + one period each for the filter and the IK integrator.
  predictor_lookahead_s: 0.044
  filter_max_velocity: [0.5, 1.0]          # m/s, rad/s
  filter_max_acceleration: [5.0, 10.0]     # m/s^2, rad/s^2
  filter_max_jerk: [400.0, 800.0]          # m/s^3, rad/s^3
  filter_position_gain: 5.0                # 1/s
  ik_joint_velocity_limit_rad_s: 2.0
  ik_joint_centering_gain: 0.0

# The robot program of Figure 6 (times after program.start_s follow eq. 36).
program:
  start_s: 10.0
  hook: hook_ur
  standoff_m: 0.06
  insertion_m: 0.04
  t_approach_s: 15.0
  t_move_s: 5.0
  t_hold_s: 5.0
  steepness: 10.0
