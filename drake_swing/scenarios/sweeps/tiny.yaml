# A tiny space for the tests: 128 x 96 cameras (same field of view as the base cameras, as
# drake_swing.testing.support.small_cameras makes them), 100 particles and a short program, so
# a trial takes seconds. The distributions exercise every part of the space file.
scenarios: []
scenario_text: |
  simulation: {time_step_s: 0.002}
  cameras:
    - {name: camera_left, p_WC: [-1.774, -0.692, 1.34], p_WT: [0.0, 0.55, 0.95], width: 128,
       height: 96, focal_px: [137.5, 137.5], principal_point_px: [63.5, 47.5]}
    - {name: camera_right, p_WC: [1.774, -0.692, 1.34], p_WT: [0.0, 0.55, 0.95], width: 128,
       height: 96, focal_px: [137.5, 137.5], principal_point_px: [63.5, 47.5]}
  estimator: {num_particles: 100, init_rounds: 2, cutoff_s: 1.0, acquisition_s: 0.5}
  program: {start_s: 1.0, t_approach_s: 0.5, t_move_s: 0.3, t_hold_s: 0.1, blend_s: 0.25}
swing:
  amplitude_deg: !Uniform {min: 0.0, max: 3.0}
  yaw_deg: !Gaussian {mean: 0.0, stddev: 0.0}
  rates_deg_s: [!Uniform {min: -1.0, max: 1.0}, 0.0, !Deterministic {value: 0.0}]
load:
  mass_kg: !UniformDiscrete {values: [0.0, 1.0]}
  hook_probability: 0.5
joint_damping_N_m_s: !Uniform {min: 0.0, max: 0.05}
camera_timing:
  latency_mean_s: !Uniform {min: 0.02, max: 0.03}
calibration:
  position_error_m: 0.001
  rotation_error_deg: 0.05
trial_timeout_s: 300.0
