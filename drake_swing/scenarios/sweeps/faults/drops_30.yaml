# Issue 12's fault sweeps: the envelope (../envelope.yaml) with one fault per trial.
# 30 % of the frames dropped, all run long.
extends: ../envelope.yaml
camera_timing:
  drop_probability: 0.3
