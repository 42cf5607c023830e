# Issue 12's fault sweeps: the envelope (../envelope.yaml) with one fault per trial.
# One camera (either) blacked out or frozen (the same image again with new stamps) for 2 s,
# at any time of the run.
extends: ../envelope.yaml
camera_fault:
  cameras: [camera_left, camera_right]
  kinds: [blackout, freeze]
  start_s: !Uniform {min: 0.0, max: 40.0}
  duration_s: 2.0
