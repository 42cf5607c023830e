# Issue 12's fault sweeps: the envelope (../envelope.yaml) with one fault per trial.
# A latency spike: every frame 200 ms late for 0.5 s, at any time of the run.
extends: ../envelope.yaml
camera_fault:
  cameras: [all]
  kinds: [delay]
  start_s: !Uniform {min: 0.0, max: 40.0}
  duration_s: 0.5
  delay_s: 0.2
