# The paper's envelope (section 1), for `drake-swing sweep --space envelope.yaml`: the swings,
# loads and sensing a cell must handle. Read by drake_swing.sweeps.space; the base scenario is
# the product's defaults, Scenario() (rigid-body model, loading onto hook_ur, full-size cameras
# rendered by the raster, 1000 particles).
# The fault sweeps (faults/*.yaml) extend this file and draw their fault last, so trial K of a
# fault sweep is trial K of this one (same seed) with the fault added.
scenarios: []

# Swing up to 10 deg away from the rest tilt (which the load sets), in any direction of the
# (phi_x, phi_y) plane, with a yaw twist of up to 10 deg and initial rates up to 10 deg/s about
# each axis.
swing:
  amplitude_deg: !Uniform {min: 0.0, max: 10.0}
  direction_deg: !Uniform {min: 0.0, max: 360.0}
  yaw_deg: !Uniform {min: -10.0, max: 10.0}
  rates_deg_s:
    - !Uniform {min: -10.0, max: 10.0}
    - !Uniform {min: -10.0, max: 10.0}
    - !Uniform {min: -10.0, max: 10.0}

# 0-5 kg anywhere a part can hang: on one of the other three hooks (a quarter of the trials
# with a load) or on a bar of the frame, not within 0.1 m of the hook the robot loads.
load:
  mass_kg: !Uniform {min: 0.0, max: 5.0}
  hook_probability: 0.25
  keep_clear_m: 0.1

# Viscous friction of the hook (per axis): from none to a decay time of ~30 s.
joint_damping_N_m_s: !Uniform {min: 0.0, max: 0.1}

# Camera timing and image noise around the base values (25 ms latency, 2 ms jitter, 1 % drops).
camera_timing:
  latency_mean_s: !Uniform {min: 0.015, max: 0.050}
  latency_std_s: !Uniform {min: 0.0, max: 0.008}
  jitter_std_s: !Uniform {min: 0.0, max: 0.004}
  drop_probability: !Uniform {min: 0.0, max: 0.05}
  noise_std: !Uniform {min: 0.0, max: 6.0}

# What a chessboard calibration achieves: each camera model up to 1 mm and 0.05 deg off.
calibration:
  position_error_m: !Uniform {min: 0.0, max: 0.001}
  rotation_error_deg: !Uniform {min: 0.0, max: 0.05}

# A trial takes 70-95 s of one core on average here (raster camera, README "Sweep"), at most
# ~260 s; past 30 min it is recorded as an error.
trial_timeout_s: 1800.0
