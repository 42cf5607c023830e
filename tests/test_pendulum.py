"""Tests of the spherical-pendulum model (drake_swing.estimation.pendulum) against Drake and
itself."""

import math

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint, SpatialInertia, UnitInertia
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_swing.estimation import kernels, pendulum

G = 9.81
THETA = np.array([0.03, -0.02, 0.6])
FRAME_DT = 1.0 / 35.0  # camera frame interval (sec. 5.1)


def _random_states(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """States within the paper's ~10 deg swing (and beyond), and per-particle parameters."""
    x = np.column_stack(
        [
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(-0.3, 0.3, n),
            rng.uniform(-np.pi, np.pi, n),
            rng.uniform(-1.0, 1.0, n),
            rng.uniform(-1.0, 1.0, n),
            rng.uniform(-1.0, 1.0, n),
        ]
    )
    theta = np.column_stack(
        [rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, n), rng.uniform(0.3, 1.2, n)]
    )
    return x, theta


def _drake_pendulum(theta3: float) -> MultibodyPlant:
    """Continuous plant: world -x-> massless A -y-> B, point mass at (0, 0, -theta3) in B.

    The joint angles are Phi_x, Phi_y of eq. 11 (R_WB = Rx(q0) Ry(q1)); no z joint, since a
    point mass has no inertia about it and the mass matrix would be singular.
    """
    plant = MultibodyPlant(time_step=0.0)
    a = plant.AddRigidBody("gimbal", SpatialInertia.Zero())
    p_BoBcm = np.array([0.0, 0.0, -theta3])
    b = plant.AddRigidBody("mass", SpatialInertia(1.0, p_BoBcm, UnitInertia.PointMass(p_BoBcm)))
    plant.AddJoint(RevoluteJoint("Phi_x", plant.world_frame(), a.body_frame(), [1.0, 0.0, 0.0]))
    plant.AddJoint(RevoluteJoint("Phi_y", a.body_frame(), b.body_frame(), [0.0, 1.0, 0.0]))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -G])
    plant.Finalize()
    return plant


def _integrate(x0: np.ndarray, theta: np.ndarray, t_end: float, dt: float) -> np.ndarray:
    """High-accuracy trajectory of `derivatives` (RK4, h = dt/4), samples every dt."""
    n = round(t_end / dt)
    xs = [np.asarray(x0, dtype=float)]
    for _ in range(n):
        xs.append(pendulum.step(xs[-1], theta, dt, substeps=4))
    return np.array(xs)


# ---------------------------------------------------------------------------------------------
# 1. Physics: agreement with Drake, stable equilibrium
# ---------------------------------------------------------------------------------------------


def test_derivatives_match_drake_point_mass_pendulum_over_2s():
    Phi0, dPhi0 = np.array([0.1, -0.07]), np.array([0.2, -0.1])
    t_end, dt, sample_every = 2.0, 1e-3, 10

    plant = _drake_pendulum(THETA[2])
    simulator = Simulator(plant)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 1e-3)
    simulator.get_mutable_integrator().set_target_accuracy(1e-12)
    context = simulator.get_mutable_context()
    plant.SetPositions(context, Phi0)
    plant.SetVelocities(context, dPhi0)
    # Drake's derivative at t = 0 matches eq. 13 (corrected) to rounding.
    xdot0 = pendulum.derivatives(np.r_[Phi0 - THETA[:2], 0.0, dPhi0, 0.0], THETA)
    np.testing.assert_allclose(
        xdot0[[3, 4]], plant.EvalTimeDerivatives(context).CopyToVector()[2:], rtol=1e-13
    )

    ours = _integrate(np.r_[Phi0 - THETA[:2], 0.0, dPhi0, 0.0], THETA, t_end, dt)
    simulator.Initialize()
    errors = []
    for i in range(sample_every, len(ours), sample_every):
        simulator.AdvanceTo(i * dt)
        q, v = plant.GetPositions(context), plant.GetVelocities(context)
        # Geometry angles phi = Phi - theta (eq. 11).
        errors.append(np.abs(ours[i, :2] - (q - THETA[:2])).max())
        np.testing.assert_allclose(ours[i, 3:5], v, atol=1e-5)
    assert context.get_time() == pytest.approx(t_end)
    print(f"max |phi - phi_drake| over {t_end} s: {max(errors):.2e} rad")
    assert max(errors) < 1e-6


def test_phi_z_rotates_freely_and_does_not_couple():
    # A point mass has no inertia about its pendulum axis: ddphi_z = 0 and phi_z leaves x/y alone.
    x0 = np.array([0.07, -0.05, 0.4, 0.2, -0.1, 0.0])
    spinning = x0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    a = _integrate(x0, THETA, 2.0, 1e-2)
    b = _integrate(spinning, THETA, 2.0, 1e-2)
    np.testing.assert_array_equal(a[:, [0, 1, 3, 4]], b[:, [0, 1, 3, 4]])
    np.testing.assert_allclose(b[:, 2], 0.4 + 0.3 * np.linspace(0.0, 2.0, len(b)), atol=1e-12)
    np.testing.assert_array_equal(b[:, 5], 0.3)


def test_hanging_pose_is_a_stable_equilibrium():
    phi_eq = pendulum.equilibrium_angles(THETA)
    np.testing.assert_array_equal(phi_eq, [-THETA[0], -THETA[1], 0.0])
    for phi_z in (0.0, 1.3):  # any phi_z
        x_eq = np.r_[phi_eq[:2], phi_z, 0.0, 0.0, 0.0]
        np.testing.assert_array_equal(pendulum.derivatives(x_eq, THETA), np.zeros(6))

    eig = np.linalg.eigvals(pendulum.jacobian_x(np.r_[phi_eq, 0.0, 0.0, 0.0], THETA))
    assert eig.real.max() <= 1e-9  # the paper's sign (mass above the pivot) gives +sqrt(g/theta3)
    omega = np.abs(eig.imag).max()
    expected_period = 2.0 * np.pi * np.sqrt(THETA[2] / G)
    assert 2.0 * np.pi / omega == pytest.approx(expected_period, rel=1e-6)


def test_energy_is_conserved_by_rk4_at_frame_rate():
    # E / (m theta3^2) = 1/2 (dPhi_y^2 + cos^2 Phi_y dPhi_x^2) - (g/theta3) cos Phi_x cos Phi_y.
    def energy(x):
        a, b = x[..., 0] + THETA[0], x[..., 1] + THETA[1]
        kinetic = 0.5 * (x[..., 4] ** 2 + np.cos(b) ** 2 * x[..., 3] ** 2)
        return kinetic - G / THETA[2] * np.cos(a) * np.cos(b)

    xs = _integrate(np.array([0.1, -0.15, 0.0, 0.5, 0.3, 0.0]), THETA, 5.0, FRAME_DT)
    drift = np.abs(energy(xs) - energy(xs[0])).max() / abs(energy(xs[0]))
    assert drift < 1e-6


# ---------------------------------------------------------------------------------------------
# 2. Analytic Jacobians vs central finite differences
# ---------------------------------------------------------------------------------------------


def _central_difference(f, z: np.ndarray, eps: float) -> np.ndarray:
    """d f / d z for one point z, shape f(z).shape + z.shape."""
    columns = []
    for j in range(z.size):
        dz = np.zeros_like(z)
        dz[j] = eps
        columns.append((f(z + dz) - f(z - dz)) / (2.0 * eps))
    return np.stack(columns, -1)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    xs, thetas = _random_states(rng, 20)
    A_all = pendulum.jacobian_x(xs, thetas)
    B_all = pendulum.jacobian_theta(xs, thetas)
    for x, theta, A, B in zip(xs, thetas, A_all, B_all, strict=True):
        A_fd = _central_difference(lambda z, th=theta: pendulum.derivatives(z, th), x, 1e-6)
        B_fd = _central_difference(lambda th, z=x: pendulum.derivatives(z, th), theta, 1e-6)
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * np.abs(A).max())
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * np.abs(B).max())


def test_vectorised_over_particles_and_parameters():
    rng = np.random.default_rng(1)
    xs, thetas = _random_states(rng, 7)
    S0 = np.zeros((7, 6, 3))
    batched = [
        pendulum.derivatives(xs, thetas),
        pendulum.jacobian_x(xs, thetas),
        pendulum.jacobian_theta(xs, thetas),
        pendulum.step(xs, thetas, FRAME_DT),
        *pendulum.step_with_sensitivity(xs, S0, thetas, FRAME_DT),
    ]
    for i in range(7):
        single = [
            pendulum.derivatives(xs[i], thetas[i]),
            pendulum.jacobian_x(xs[i], thetas[i]),
            pendulum.jacobian_theta(xs[i], thetas[i]),
            pendulum.step(xs[i], thetas[i], FRAME_DT),
            *pendulum.step_with_sensitivity(xs[i], S0[i], thetas[i], FRAME_DT),
        ]
        for b, s in zip(batched, single, strict=True):
            np.testing.assert_allclose(b[i], s, rtol=1e-14, atol=1e-14)
    # Shared parameters (3,) broadcast against (N, 6) (bitwise in numpy; `step` runs the compiled
    # kernel for this case, see section 6); a (2, 7, 6) stack keeps its shape.
    tiled = pendulum.step(xs, np.tile(THETA, (7, 1)), FRAME_DT)
    np.testing.assert_array_equal(pendulum._step_numpy(xs, THETA, FRAME_DT), tiled)
    np.testing.assert_allclose(pendulum.step(xs, THETA, FRAME_DT), tiled, rtol=1e-14, atol=1e-14)
    assert pendulum.step(np.stack([xs, xs]), THETA, FRAME_DT).shape == (2, 7, 6)
    assert pendulum.step(xs[0], thetas, FRAME_DT).shape == (7, 6)


# ---------------------------------------------------------------------------------------------
# 3. Sensitivity of the discrete map F_d
# ---------------------------------------------------------------------------------------------


def test_step_with_sensitivity_matches_finite_differences_of_step():
    rng = np.random.default_rng(2)
    xs, thetas = _random_states(rng, 10)
    x_next, S_next = pendulum.step_with_sensitivity(xs, np.zeros((10, 6, 3)), thetas, FRAME_DT)
    np.testing.assert_array_equal(x_next, pendulum.step(xs, thetas, FRAME_DT))
    for x, theta, S in zip(xs, thetas, S_next, strict=True):
        S_fd = _central_difference(lambda th, z=x: pendulum.step(z, th, FRAME_DT), theta, 1e-6)
        np.testing.assert_allclose(S, S_fd, rtol=1e-6, atol=1e-6 * np.abs(S).max())


def test_sensitivity_composes_over_steps():
    # Starting from a non-zero S, the result is d x_k / d theta through both steps (chain rule).
    x0 = np.array([0.1, -0.05, 0.0, 0.3, -0.2, 0.1])

    def two_steps(th):
        return pendulum.step(pendulum.step(x0, th, FRAME_DT), th, FRAME_DT)

    x1, S1 = pendulum.step_with_sensitivity(x0, np.zeros((6, 3)), THETA, FRAME_DT)
    x2, S2 = pendulum.step_with_sensitivity(x1, S1, THETA, FRAME_DT)
    np.testing.assert_array_equal(x2, two_steps(THETA))
    S_fd = _central_difference(two_steps, THETA, 1e-6)
    np.testing.assert_allclose(S2, S_fd, rtol=1e-6, atol=1e-6 * np.abs(S2).max())


def test_euler_sensitivity_matches_finite_differences_of_step_euler():
    x0 = np.array([0.1, -0.05, 0.0, 0.3, -0.2, 0.1])
    x1, S1 = pendulum.step_euler_with_sensitivity(x0, np.zeros((6, 3)), THETA, FRAME_DT)
    np.testing.assert_array_equal(x1, pendulum.step_euler(x0, THETA, FRAME_DT))
    S_fd = _central_difference(lambda th: pendulum.step_euler(x0, th, FRAME_DT), THETA, 1e-6)
    np.testing.assert_allclose(S1, S_fd, rtol=1e-6, atol=1e-6 * np.abs(S1).max())


# ---------------------------------------------------------------------------------------------
# 4. RK4 at 4 substeps vs the paper's Euler at 0.2 ms over one camera frame
# ---------------------------------------------------------------------------------------------


def test_rk4_four_substeps_beats_euler_at_0p2ms_over_one_frame():
    rng = np.random.default_rng(3)
    xs, thetas = _random_states(rng, 50)
    S0 = np.zeros((50, 6, 3))
    x_ref, S_ref = pendulum.step_with_sensitivity(xs, S0, thetas, FRAME_DT, substeps=200)
    x_rk4, S_rk4 = pendulum.step_with_sensitivity(xs, S0, thetas, FRAME_DT, substeps=4)
    x_eul, S_eul = pendulum.step_euler_with_sensitivity(xs, S0, thetas, FRAME_DT)

    err = {
        "RK4 x4 state": np.abs(x_rk4 - x_ref).max(),
        "Euler 0.2 ms state": np.abs(x_eul - x_ref).max(),
        "RK4 x4 sensitivity": np.abs(S_rk4 - S_ref).max(),
        "Euler 0.2 ms sensitivity": np.abs(S_eul - S_ref).max(),
    }
    for name, value in err.items():
        print(f"max error over one 1/35 s frame, {name}: {value:.3e}")
    assert err["RK4 x4 state"] < err["Euler 0.2 ms state"]
    assert err["RK4 x4 sensitivity"] < err["Euler 0.2 ms sensitivity"]


def test_euler_substep_count():
    x0 = np.array([0.1, -0.05, 0.0, 0.3, -0.2, 0.1])
    # 0.002 / 2e-4 is 10.000000000000002 in floating point: still 10 substeps of 2e-4.
    by_hand = x0
    for _ in range(10):
        by_hand = by_hand + 2e-4 * pendulum.derivatives(by_hand, THETA)
    np.testing.assert_array_equal(pendulum.step_euler(x0, THETA, 0.002), by_hand)
    # 1/35 s is not a multiple of 0.2 ms: ceil gives 143 substeps of 1/(35*143) s.
    by_hand, h = x0, FRAME_DT / 143
    for _ in range(143):
        by_hand = by_hand + h * pendulum.derivatives(by_hand, THETA)
    np.testing.assert_array_equal(pendulum.step_euler(x0, THETA, FRAME_DT), by_hand)


# ---------------------------------------------------------------------------------------------
# 5. Input validation
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("theta3", [0.0, -0.5, np.nan])
def test_non_positive_theta3_is_rejected(theta3):
    x = np.zeros(6)
    with pytest.raises(ValueError, match=r"theta\[\.\.\., 2\].*must be > 0"):
        pendulum.derivatives(x, [0.0, 0.0, theta3])
    with pytest.raises(ValueError, match="theta3"):
        pendulum.step_with_sensitivity(x, np.zeros((6, 3)), [0.0, 0.0, theta3], FRAME_DT)


def test_wrong_shapes_are_rejected():
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 6\)"):
        pendulum.derivatives(np.zeros(5), THETA)
    with pytest.raises(ValueError, match=r"x must have shape"):
        pendulum.step(np.zeros((10, 5)), THETA, FRAME_DT)
    with pytest.raises(ValueError, match=r"theta must have shape \(3,\)"):
        pendulum.jacobian_x(np.zeros(6), np.ones(2))
    with pytest.raises(ValueError, match=r"S \(sensitivity dx/dtheta\) must have shape"):
        pendulum.step_with_sensitivity(np.zeros(6), np.zeros((3, 6)), THETA, FRAME_DT)
    with pytest.raises(ValueError, match="do not broadcast"):
        pendulum.derivatives(np.zeros((4, 6)), np.tile(THETA, (3, 1)))


def test_bad_step_arguments_are_rejected():
    x = np.zeros(6)
    with pytest.raises(ValueError, match="dt must be"):
        pendulum.step(x, THETA, 0.0)
    with pytest.raises(ValueError, match="substeps must be an integer >= 1"):
        pendulum.step(x, THETA, FRAME_DT, substeps=0)
    with pytest.raises(ValueError, match="h must be"):
        pendulum.step_euler(x, THETA, FRAME_DT, h=-1e-4)


# ---------------------------------------------------------------------------------------------
# 6. Compiled kernels (numba) vs the numpy path
# ---------------------------------------------------------------------------------------------

KERNELS = (
    "_step_kernel",
    "_step_kernel_parallel",
    "_sensitivity_kernel",
    "_sensitivity_kernel_parallel",
)


@pytest.fixture
def kernel_calls(monkeypatch):
    """Names of the kernels the public functions call during the test."""
    calls = []

    def spy(name):
        kernel = getattr(pendulum, name)

        def call(*args):
            calls.append(name)
            return kernel(*args)

        return call

    for name in KERNELS:
        monkeypatch.setattr(pendulum, name, spy(name))
    return calls


def _shared_theta_inputs(rng: np.random.Generator, n: int):
    xs, _ = _random_states(rng, n)
    S = rng.normal(0.0, 0.5, (n, 6, 3))
    theta = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 1.2)])
    return xs, S, theta


@pytest.mark.parametrize("n", [1, 7, 1000])
def test_kernels_match_numpy(n, kernel_calls):
    rng = np.random.default_rng(100 + n)
    xs, S, theta = _shared_theta_inputs(rng, n)
    for substeps, S0 in [(4, np.zeros((n, 6, 3))), (4, S), (1, S), (7, S)]:
        x_nb, S_nb = pendulum.step_with_sensitivity(xs, S0, theta, FRAME_DT, substeps)
        x_np, S_np = pendulum._step_with_sensitivity_numpy(xs, S0, theta, FRAME_DT, substeps)
        np.testing.assert_allclose(x_nb, x_np, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(S_nb, S_np, rtol=1e-12, atol=1e-12)
        x_state = pendulum.step(xs, theta, FRAME_DT, substeps)
        np.testing.assert_allclose(
            x_state, pendulum._step_numpy(xs, theta, FRAME_DT, substeps), rtol=1e-12, atol=1e-12
        )
        # As in numpy, the state-only kernel gives exactly the states of the sensitivity one.
        np.testing.assert_array_equal(x_state, x_nb)
    suffix = "_parallel" if pendulum._use_parallel(n) else ""
    assert kernel_calls == [f"_sensitivity_kernel{suffix}", f"_step_kernel{suffix}"] * 4


def test_dispatch_falls_back_to_numpy(kernel_calls):
    rng = np.random.default_rng(5)
    xs, thetas = _random_states(rng, 7)
    S = rng.normal(0.0, 0.5, (7, 6, 3))
    cases = [
        (xs[0], S[0], THETA),  # one particle, 1-D x
        (xs, S, thetas),  # per-particle theta
        (np.stack([xs, xs]), np.stack([S, S]), THETA),  # (2, 7, 6) stack
    ]
    for x, S0, theta in cases:
        np.testing.assert_array_equal(
            pendulum.step(x, theta, FRAME_DT), pendulum._step_numpy(x, theta, FRAME_DT)
        )
        for a, b in zip(
            pendulum.step_with_sensitivity(x, S0, theta, FRAME_DT),
            pendulum._step_with_sensitivity_numpy(x, S0, theta, FRAME_DT),
            strict=True,
        ):
            np.testing.assert_array_equal(a, b)
    assert kernel_calls == []
    # (N, 6) with shared theta takes the kernels, also with one S (6, 3) broadcast to all.
    x_next = pendulum.step(xs, THETA, FRAME_DT)
    np.testing.assert_array_equal(
        pendulum.step_with_sensitivity(xs, S[0], THETA, FRAME_DT)[0], x_next
    )
    np.testing.assert_allclose(
        pendulum.step_with_sensitivity(xs, S[0], THETA, FRAME_DT)[1],
        pendulum._step_with_sensitivity_numpy(xs, S[0], THETA, FRAME_DT)[1],
        rtol=1e-12,
        atol=1e-12,
    )
    assert kernel_calls == ["_step_kernel"] + ["_sensitivity_kernel"] * 2
    with pytest.raises(ValueError, match="do not broadcast"):
        pendulum.step_with_sensitivity(xs, S[:3], THETA, FRAME_DT)


def test_kernel_inputs_are_normalised_to_one_signature():
    rng = np.random.default_rng(6)
    xs, S, theta = _shared_theta_inputs(rng, 20)
    x_ref, S_ref = pendulum.step_with_sensitivity(xs, S, theta, FRAME_DT)
    read_only = xs.copy()
    read_only.flags.writeable = False
    odd_inputs = [
        (np.asfortranarray(xs), np.asfortranarray(S), theta),
        (read_only, S, theta),
        (xs, S, np.repeat(theta, 2)[::2]),  # strided theta view
        (xs.tolist(), S.tolist(), theta.tolist()),
    ]
    for x, S0, th in odd_inputs:
        x_next, S_next = pendulum.step_with_sensitivity(x, S0, th, FRAME_DT)
        np.testing.assert_array_equal(x_next, x_ref)
        np.testing.assert_array_equal(S_next, S_ref)
        np.testing.assert_array_equal(pendulum.step(x, th, FRAME_DT), x_ref)
    assert len(pendulum._sensitivity_kernel.signatures) == 1
    assert len(pendulum._step_kernel.signatures) == 1
    assert pendulum.step(np.zeros((0, 6)), THETA, FRAME_DT).shape == (0, 6)


def test_out_of_range_and_non_finite_particles_are_redone_by_numpy(kernel_calls):
    rng = np.random.default_rng(7)
    xs, S, theta = _shared_theta_inputs(rng, 40)
    xs[3, 0] = 2e5  # beyond the kernel's sin/cos range
    xs[11, 4] = np.nan
    xs[12, 0] = np.inf
    xs[20, 1] = np.pi / 2 - theta[1]  # cos Phi_y = 0 (to rounding): the model's singularity
    redone = [3, 11, 12, 20]
    with np.errstate(all="ignore"):
        x_nb, S_nb = pendulum.step_with_sensitivity(xs, S, theta, FRAME_DT)
        x_np, S_np = pendulum._step_with_sensitivity_numpy(xs, S, theta, FRAME_DT)
        x_state = pendulum.step(xs, theta, FRAME_DT)
    np.testing.assert_array_equal(x_nb[redone], x_np[redone])
    np.testing.assert_array_equal(S_nb[redone], S_np[redone])
    np.testing.assert_array_equal(x_state, x_nb)
    assert not np.isfinite(x_nb[[11, 12, 20]]).all(axis=1).any()
    np.testing.assert_allclose(x_nb, x_np, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(S_nb, S_np, rtol=1e-12, atol=1e-12)
    assert kernel_calls == ["_sensitivity_kernel", "_step_kernel"]


def test_parallel_kernels_equal_serial(monkeypatch, kernel_calls):
    rng = np.random.default_rng(8)
    xs, S, theta = _shared_theta_inputs(rng, 1000)

    def run():
        return *pendulum.step_with_sensitivity(xs, S, theta, FRAME_DT), pendulum.step(
            xs, theta, FRAME_DT
        )

    monkeypatch.setattr(pendulum, "PARALLEL_MIN_PARTICLES", None)
    serial = run()
    monkeypatch.setattr(pendulum, "PARALLEL_MIN_PARTICLES", 100)
    monkeypatch.setattr(kernels.numba, "get_num_threads", lambda: 2)
    for a, b in zip(serial, run(), strict=True):
        np.testing.assert_array_equal(a, b)
    assert kernel_calls == ["_sensitivity_kernel", "_step_kernel",
                            "_sensitivity_kernel_parallel", "_step_kernel_parallel"]
    # With one numba thread the serial kernels run whatever the size.
    monkeypatch.setattr(kernels.numba, "get_num_threads", lambda: 1)
    run()
    assert kernel_calls[4:] == ["_sensitivity_kernel", "_step_kernel"]


def test_kernel_sincos_is_within_2_ulp_of_libm():
    rng = np.random.default_rng(9)
    k = np.arange(-40.0, 41.0)
    args = np.concatenate(
        [
            rng.uniform(-np.pi / 4, np.pi / 4, 500),
            rng.uniform(-10.0, 10.0, 1000),
            rng.uniform(-1e5, 1e5, 500),  # up to the kernel's range limit
            k * (np.pi / 2),  # quadrant boundaries, where the argument reduction cancels
            k * (np.pi / 2) + 1e-9,
            [0.0, 1e-300, np.pi / 4, -np.pi / 4],
        ]
    )
    ours = np.array([pendulum._nb_sincos(a) for a in args])
    libm = np.array([(math.sin(a), math.cos(a)) for a in args])
    np.testing.assert_array_less(np.abs(ours - libm), 2.01 * np.spacing(np.abs(libm)))


def test_warm_up_compiles_all_kernels():
    pendulum.warm_up()
    for name in KERNELS:
        assert getattr(pendulum, name).signatures, name
