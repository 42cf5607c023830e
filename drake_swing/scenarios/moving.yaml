# Paper 5.3, Figure 7b / 8b: no load, the trolley swinging. The swing is about y (in the
# trolley's plane, across the hooks), 4 deg from its rest tilt, so theta3 is identifiable and
# compares with the equivalent pendulum length about y (0.9115 m).
trolley:
  load: null
  initial_angles_deg: [0.249, 4.0, 0.0]
  initial_rates_deg_s: [0.0, 0.0, 0.0]
