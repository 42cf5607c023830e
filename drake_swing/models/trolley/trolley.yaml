# Geometry of the conveyor trolley (paper 5.3): a frame welded from 8 mm x 8 mm square steel bars,
# hanging from the conveyor pivot P. Frame B: origin at the pivot, z up, axes parallel to W when the
# joint angles are zero. Each bar runs between two points given in B (metres).
#
# This file is the single description of the trolley. From it drake_swing.trolley generates the
# SDF the simulator loads (models/trolley/trolley.sdf, `make models`) and the estimator's visual
# model of line segments (paper eq. 26-28), so the two can never disagree.
bar_width_m: 0.008
density_kg_m3: 7850.0      # structural steel
bars:
  - {name: hanger,     p_B: [0.0, 0.0, 0.0],     q_B: [0.0, 0.0, -0.20]}
  - {name: top,        p_B: [-0.30, 0.0, -0.20], q_B: [0.30, 0.0, -0.20]}
  - {name: upright_l,  p_B: [-0.30, 0.0, -0.20], q_B: [-0.30, 0.0, -1.20]}
  - {name: upright_r,  p_B: [0.30, 0.0, -0.20],  q_B: [0.30, 0.0, -1.20]}
  - {name: cross_1,    p_B: [-0.30, 0.0, -0.45], q_B: [0.30, 0.0, -0.45]}
  - {name: cross_2,    p_B: [-0.30, 0.0, -0.70], q_B: [0.30, 0.0, -0.70]}
  - {name: cross_3,    p_B: [-0.30, 0.0, -0.95], q_B: [0.30, 0.0, -0.95]}
  - {name: bottom,     p_B: [-0.30, 0.0, -1.20], q_B: [0.30, 0.0, -1.20]}
  # Loading hooks: straight pins towards the robot (-y); a part's bore slides over them.
  - {name: hook_ul,    p_B: [-0.15, 0.0, -0.45], q_B: [-0.15, -0.09, -0.45], hook: true}
  - {name: hook_ur,    p_B: [0.15, 0.0, -0.45],  q_B: [0.15, -0.09, -0.45],  hook: true}
  - {name: hook_ll,    p_B: [-0.15, 0.0, -0.70], q_B: [-0.15, -0.09, -0.70], hook: true}
  - {name: hook_lr,    p_B: [0.15, 0.0, -0.70],  q_B: [0.15, -0.09, -0.70],  hook: true}
