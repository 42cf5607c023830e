# Issue 12's fault sweeps: the envelope (../envelope.yaml) with one fault per trial.
# Both cameras blacked out for 2 s, starting during the insertion (program.start_s 10 s +
# t_approach_s 15 s: the move onto the hook runs from 25 s to 30 s when tracking starts on time).
extends: ../envelope.yaml
camera_fault:
  cameras: [all]
  kinds: [blackout]
  start_s: !Uniform {min: 25.0, max: 30.0}
  duration_s: 2.0
