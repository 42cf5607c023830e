"""The rest tilt from a tracked swing (drake_swing.estimation.rest_tilt), the estimator's
acquisition."""

import numpy as np
import pytest

from drake_swing.estimation import rest_tilt, rigid_pendulum
from drake_swing.estimation.dynamics import default_trolley
from drake_swing.math.euler import rotation_xyz


@pytest.mark.parametrize("theta12_deg", [(0.0, 0.0), (3.0, -19.4), (-8.0, 25.0), (30.0, 5.0)])
def test_tilt_inverts_the_centre_of_mass_direction(theta12_deg):
    theta = np.r_[np.radians(theta12_deg), 0.6, 0.3]
    p_BCm, _ = rigid_pendulum.com_position(theta)
    np.testing.assert_allclose(rest_tilt.tilt_from_direction(p_BCm), theta[:2], atol=1e-12)
    # At rest with phi_z = 0 (R1) the trolley shows (-theta1, -theta2): g_B is p_BCm's direction.
    g_B = rest_tilt.gravity_in_body(np.r_[-theta[:2], 0.0])
    np.testing.assert_allclose(g_B, p_BCm / np.linalg.norm(p_BCm), atol=1e-12)


def test_yaw_leaves_the_rest_direction_unchanged():
    """Any phi_z is an equilibrium too: turned about the vertical through the pivot, the
    trolley at rest still sees gravity along p_BCm."""
    theta = np.r_[np.radians([4.0, -15.0]), 0.6, 0.3]
    p_BCm, _ = rigid_pendulum.com_position(theta)
    u = p_BCm / np.linalg.norm(p_BCm)
    R_rest = rotation_xyz(np.r_[-theta[:2], 0.0])
    for yaw in np.radians([-80.0, -20.0, 35.0, 170.0]):
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_rest
        np.testing.assert_allclose(R.T @ [0.0, 0.0, -1.0], u, atol=1e-12)


def test_empty_direction_is_refused():
    with pytest.raises(ValueError, match="non-zero"):
        rest_tilt.tilt_from_direction(np.zeros(3))


@pytest.mark.parametrize("start_s", [0.0, 0.4, 1.1])
def test_a_window_of_a_twisted_swing_gives_its_rest_tilt(start_s):
    """The rigid body released 11 deg from a 19.4 deg rest tilt with a twist and rates, turning
    39-60 deg on its hook, seen for 2.5 s from any phase: the midpoint of the extremes recovers
    the tilt within 1.5 deg (0.01-1.45 deg here; the plain mean of the same frames 0.1-2.0 deg),
    a start the ascent refines (the envelope's loads reach 28 deg from upright)."""
    theta = np.r_[np.radians([1.0, -19.4]), 0.55, 0.6]
    P = rigid_pendulum.parameter_duals(theta, default_trolley().mass, default_trolley().p_BCm,
                                       default_trolley().I_BP)
    x = np.r_[np.radians([-1.0 + 8.0, 19.4 - 8.0, 5.0]), np.radians([9.0, -2.0, 9.0])][None, :]
    dt = 1.0 / 35.0
    window, means, t = None, [], 0.0
    while window is None or window.span_s < 2.5:
        if t >= start_s:
            window = (rest_tilt.RestWindow.start(t, x[0]) if window is None
                      else window.add(t, x[0]))
            means.append(rest_tilt.gravity_in_body(x[0]))
        x, t = rigid_pendulum.step(x, P, dt, 4), t + dt
    yaw_turned = np.degrees(abs(x[0, 2] - np.radians(5.0)))
    tilt = np.degrees(window.tilt())
    print(f"\nfrom {start_s} s: tilt {tilt.round(3)} deg (true 1.0, -19.4), mean "
          f"{np.degrees(rest_tilt.tilt_from_direction(np.mean(means, 0))).round(3)}, "
          f"yaw turned {yaw_turned:.1f} deg")
    np.testing.assert_allclose(tilt, [1.0, -19.4], atol=1.5)


def test_the_point_mass_window_ignores_yaw():
    """The point mass's tilt is eq. 11's (-phi_x, -phi_y) at any phi_z."""
    phi = np.radians([-3.0, 12.0, 40.0])
    window = rest_tilt.RestWindow.start(0.0, phi, with_yaw=False)
    np.testing.assert_allclose(window.tilt(), [-phi[0], -phi[1]], atol=1e-12)
