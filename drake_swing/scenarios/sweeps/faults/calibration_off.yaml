# Issue 12's fault sweeps: the envelope (../envelope.yaml) with one fault per trial.
# Each camera model 5 mm and 0.3 deg off the true camera (a bad calibration, 5x / 6x the
# envelope's).
extends: ../envelope.yaml
calibration:
  position_error_m: 0.005
  rotation_error_deg: 0.3
