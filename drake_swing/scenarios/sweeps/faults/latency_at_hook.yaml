# Issue 12's fault sweeps: the envelope (../envelope.yaml) with one fault per trial.
# A latency spike with the tube at the hook: every frame 200 ms late for 0.5 s, starting in
# step 4 of a program that goes on time (insertion, hold and unload at 25-40 s: program.start_s
# 10 s plus the 15 s approach). latency_spike.yaml draws its start over the whole run, where
# it seldom meets the tube on the hook.
extends: ../envelope.yaml
camera_fault:
  cameras: [all]
  kinds: [delay]
  start_s: !Uniform {min: 25.0, max: 39.5}
  duration_s: 0.5
  delay_s: 0.2
