# Paper 5.3, Figure 7a / 8a: the trolley at rest with a heavy load on the upper right position.
# It hangs at its equilibrium tilt phi_eq (0.131, 9.667) deg, which the estimator must learn as
# theta1 = -0.131 deg, theta2 = -9.667 deg; theta3 is not identifiable at rest.
trolley:
  load: {mass_kg: 3.0, p_BL: [0.20, 0.0, -0.55]}
  initial_angles_deg: [0.131, 9.667, 0.0]
  initial_rates_deg_s: [0.0, 0.0, 0.0]
