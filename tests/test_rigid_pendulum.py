"""The rigid-body trolley model (drake_swing.estimation.rigid_pendulum) against Drake and itself."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint, SpatialInertia, UnitInertia
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator

from drake_swing.estimation import rigid_pendulum as rp
from drake_swing.estimation.dynamics import TrolleyDynamics, default_trolley, from_port
from drake_swing.math.trolley import load_mass_properties

G = 9.81
FRAME_DT = 1.0 / 35.0


def _random_body(rng: np.random.Generator) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, p_BCm and J = I_BBo / m of a random physical rigid body hanging below its pivot.

    I_BCm / m = tr(Sigma) 1 - Sigma with Sigma a random second moment (PSD), so J satisfies the
    triangle inequality by construction; the parallel-axis term moves it to the pivot Bo.
    """
    A = rng.normal(size=(3, 3)) * rng.uniform(0.05, 0.4)
    Sigma = A @ A.T
    c = np.r_[rng.uniform(-0.2, 0.2, 2), -rng.uniform(0.3, 1.0)]
    J = np.trace(Sigma) * np.eye(3) - Sigma + c @ c * np.eye(3) - np.outer(c, c)
    return rng.uniform(0.5, 10.0), c, J


def _plant(mass: float, c: np.ndarray, J: np.ndarray) -> MultibodyPlant:
    """world -x-> massless -y-> massless -z-> B, the trolley's joint chain (math.trolley)."""
    plant = MultibodyPlant(time_step=0.0)
    gx = plant.AddRigidBody("gimbal_x", SpatialInertia.Zero())
    gy = plant.AddRigidBody("gimbal_y", SpatialInertia.Zero())
    body = plant.AddRigidBody("B", SpatialInertia(
        mass, c, UnitInertia(J[0, 0], J[1, 1], J[2, 2], J[0, 1], J[0, 2], J[1, 2])))
    plant.AddJoint(RevoluteJoint("x", plant.world_frame(), gx.body_frame(), [1.0, 0.0, 0.0]))
    plant.AddJoint(RevoluteJoint("y", gx.body_frame(), gy.body_frame(), [0.0, 1.0, 0.0]))
    plant.AddJoint(RevoluteJoint("z", gy.body_frame(), body.body_frame(), [0.0, 0.0, 1.0]))
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -G])
    plant.Finalize()
    return plant


def _random_state(rng: np.random.Generator) -> np.ndarray:
    return np.r_[rng.uniform(-0.5, 0.5, 2), rng.uniform(-np.pi, np.pi), rng.uniform(-1, 1, 3)]


@pytest.mark.parametrize("seed", range(4))
def test_derivatives_match_drake_for_random_rigid_bodies(seed):
    rng = np.random.default_rng(seed)
    mass, c, J = _random_body(rng)
    plant = _plant(mass, c, J)
    context = plant.CreateDefaultContext()
    P = rp.physical_duals(J, c)
    for _ in range(20):
        x = _random_state(rng)
        plant.SetPositions(context, x[:3])
        plant.SetVelocities(context, x[3:])
        np.testing.assert_allclose(rp.derivatives(x, P),
                                   plant.EvalTimeDerivatives(context).CopyToVector(),
                                   rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", range(3))
def test_trajectory_matches_drake_over_2s(seed):
    rng = np.random.default_rng(10 + seed)
    mass, c, J = _random_body(rng)
    plant = _plant(mass, c, J)
    P = rp.physical_duals(J, c)
    x0 = np.r_[rng.uniform(-0.3, 0.3, 2), rng.uniform(-1, 1), rng.uniform(-0.5, 0.5, 3)]
    simulator = Simulator(plant)
    ResetIntegratorFromFlags(simulator, "runge_kutta5", 1e-3)
    simulator.get_mutable_integrator().set_target_accuracy(1e-14)
    context = simulator.get_mutable_context()
    plant.SetPositions(context, x0[:3])
    plant.SetVelocities(context, x0[3:])
    simulator.Initialize()
    x, dt, errors = x0, 0.01, []
    for k in range(1, 201):
        x = rp.step(x, P, dt, substeps=8)
        simulator.AdvanceTo(k * dt)
        drake = np.r_[plant.GetPositions(context), plant.GetVelocities(context)]
        errors.append(np.abs(x - drake).max())
    print(f"max |x - x_drake| over 2 s: {max(errors):.2e}")
    assert max(errors) < 1e-9


def _central_difference(f, z: np.ndarray, eps: float) -> np.ndarray:
    cols = []
    for j in range(z.size):
        dz = np.zeros_like(z)
        dz[j] = eps
        cols.append((f(z + dz) - f(z - dz)) / (2 * eps))
    return np.stack(cols, -1)


THETA = np.array([0.03, -0.12, 0.62, 0.35])


def _P(theta):
    t = default_trolley()
    return rp.parameter_duals(theta, t.mass, t.p_BCm, t.I_BP)


def test_parameterisation_derivatives_match_finite_differences():
    t = default_trolley()
    J, dJ, c, dc = rp.pivot_inertia(THETA, t.mass, t.p_BCm, t.I_BP)
    dJ_fd = _central_difference(lambda th: rp.pivot_inertia(th, t.mass, t.p_BCm, t.I_BP)[0],
                                THETA, 1e-7)
    dc_fd = _central_difference(lambda th: rp.com_position(th)[0], THETA, 1e-7)
    np.testing.assert_allclose(dJ, dJ_fd, atol=1e-7)
    np.testing.assert_allclose(dc, dc_fd, atol=1e-8)
    # R1: at rest with phi_z = 0 the trolley shows (-theta1, -theta2) and |p_BCm| = theta3.
    np.testing.assert_allclose(rp.derivatives(np.r_[-THETA[0], -THETA[1], 0, 0, 0, 0],
                                              _P(THETA)), 0.0, atol=1e-14)
    assert np.linalg.norm(c) == pytest.approx(THETA[2])


def test_the_load_model_is_the_trolley_with_a_point_load():
    # R2 against math.trolley's own mass properties of the trolley with a (tiny) sphere load.
    trolley = default_trolley()
    load = load_mass_properties(3.0, np.array([0.2, 0.0, -0.55]), 1e21)  # r -> 0: a point
    both = trolley.combined(load)
    phi = both.equilibrium_angles()
    theta = np.r_[-phi, np.linalg.norm(both.p_BCm), load.mass / both.mass]
    J, _, c, _ = rp.pivot_inertia(theta, trolley.mass, trolley.p_BCm, trolley.I_BP)
    np.testing.assert_allclose(c, both.p_BCm, atol=1e-12)
    np.testing.assert_allclose(J, both.I_BP / both.mass, atol=1e-9)
    # Positive definite, triangle inequality.
    eig = np.linalg.eigvalsh(J)
    assert eig.min() > 0 and 2 * eig.max() <= eig.sum() + 1e-12


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(5)
    P = _P(THETA)
    for _ in range(10):
        x = _random_state(rng)
        A = rp.jacobian_x(x, P)
        B = rp.jacobian_theta(x, P)
        A_fd = _central_difference(lambda z: rp.derivatives(z, P), x, 1e-6)
        B_fd = _central_difference(lambda th, z=x: rp.derivatives(z, _P(th)), THETA, 1e-6)
        np.testing.assert_allclose(A, A_fd, rtol=1e-6, atol=1e-6 * np.abs(A).max())
        np.testing.assert_allclose(B, B_fd, rtol=1e-6, atol=1e-6 * np.abs(B).max())


@pytest.mark.parametrize("parallel", [False, True])
def test_step_sensitivity_matches_finite_differences_of_step(parallel, monkeypatch):
    monkeypatch.setattr(rp, "PARALLEL_MIN_PARTICLES", 0 if parallel else None)
    rng = np.random.default_rng(7)
    xs = np.array([_random_state(rng) for _ in range(40)])
    x_next, S = rp.step_with_sensitivity(xs, 0.0, _P(THETA), FRAME_DT, 2)
    np.testing.assert_array_equal(x_next, rp.step(xs, _P(THETA), FRAME_DT, 2))
    for i in range(0, 40, 8):
        S_fd = _central_difference(lambda th, z=xs[i]: rp.step(z, _P(th), FRAME_DT, 2), THETA,
                                   1e-6)
        np.testing.assert_allclose(S[i], S_fd, rtol=1e-6, atol=1e-6 * np.abs(S[i]).max())


def test_sensitivity_composes_over_steps():
    x0 = np.array([0.1, -0.05, 0.3, 0.3, -0.2, 0.4])

    def two_steps(th):
        return rp.step(rp.step(x0, _P(th), FRAME_DT), _P(th), FRAME_DT)

    x1, S1 = rp.step_with_sensitivity(x0, 0.0, _P(THETA), FRAME_DT)
    x2, S2 = rp.step_with_sensitivity(x1, S1, _P(THETA), FRAME_DT)
    np.testing.assert_allclose(x2, two_steps(THETA), rtol=0, atol=1e-15)
    np.testing.assert_allclose(S2, _central_difference(two_steps, THETA, 1e-6), rtol=1e-6,
                               atol=1e-6 * np.abs(S2).max())


def test_energy_is_conserved():
    P = _P(THETA)
    t = default_trolley()
    J, _, c, _ = rp.pivot_inertia(THETA, t.mass, t.p_BCm, t.I_BP)
    from drake_swing.math.euler import rotation_xyz

    def energy(x):
        a, b, z = x[:3]
        E = np.array([[np.cos(b) * np.cos(z), np.sin(z), 0],
                      [-np.cos(b) * np.sin(z), np.cos(z), 0], [np.sin(b), 0, 1]])
        w = E @ x[3:]
        return 0.5 * w @ J @ w + G * (rotation_xyz(x[:3]) @ c)[2]

    x = np.array([0.2, -0.3, 0.5, 0.4, 0.3, 1.0])
    e0 = energy(x)
    for _ in range(175):
        x = rp.step(x, P, FRAME_DT, 2)
    assert abs(energy(x) - e0) < 1e-7 * abs(e0)


def test_a_twisted_two_axis_swing_turns_the_rigid_body_but_not_the_point_mass():
    x0 = np.array([0.1, -0.12, 0.0, 0.0, 0.0, 0.0])
    rigid = TrolleyDynamics("rigid_body", default_trolley())
    point = TrolleyDynamics("point_mass", default_trolley())
    xr, xp = x0, x0
    for _ in range(70):
        xr = rigid.step(xr, THETA, FRAME_DT, 2)
        xp = point.step(xp, THETA[:3], FRAME_DT, 2)
    assert abs(xp[2]) == 0.0
    assert abs(xr[2]) > np.radians(1.0)


def test_the_port_selects_the_model():
    t = default_trolley()
    dynamics, theta = from_port(np.r_[THETA[:3], 1.0], t)
    assert dynamics.model == "point_mass" and theta.shape == (3,)
    dynamics, theta = from_port(THETA, t)
    assert dynamics.model == "rigid_body" and np.array_equal(theta, THETA)
    for model in ("point_mass", "rigid_body"):
        d = TrolleyDynamics(model, t)
        back, _ = from_port(d.port_theta(THETA[:d.num_parameters]), t)
        assert back.model == model


def test_bad_inputs_are_rejected():
    with pytest.raises(ValueError, match="theta4"):
        _P(np.array([0.0, 0.0, 0.6, 0.0]))
    with pytest.raises(ValueError, match=r"theta must have shape \(4,\)"):
        _P(np.zeros(3))
    with pytest.raises(ValueError, match="positive definite"):
        rp.physical_duals(-np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match=r"x must have shape"):
        rp.derivatives(np.zeros(5), _P(THETA))
    with pytest.raises(ValueError, match="dt must be"):
        rp.step(np.zeros(6), _P(THETA), 0.0)
    with pytest.raises(ValueError, match="model 'x' is unknown"):
        TrolleyDynamics("x", default_trolley())


def _information(x0: np.ndarray, theta: np.ndarray, seconds: float = 10.0) -> np.ndarray:
    """Fisher information of theta in the angles seen at the camera rate over `seconds`, for
    angle noise of 0.01 deg per frame: sum_k S_k^T S_k / sigma^2 (S_k = d phi_k / d theta)."""
    P, sigma = _P(theta), np.radians(0.01)
    x, S, F = x0, np.zeros((6, 4)), np.zeros((4, 4))
    for _ in range(int(seconds * 35)):
        x, S = rp.step_with_sensitivity(x, S, P, FRAME_DT, 2)
        F += S[:3].T @ S[:3] / sigma**2
    return F


def test_which_motion_identifies_which_parameters():
    # The stationary experiment's load (3 kg on the upper right): the rest pose is -theta1, -theta2.
    trolley = default_trolley()
    load = load_mass_properties(3.0, np.array([0.2, 0.0, -0.55]), 7850.0)
    both = trolley.combined(load)
    phi = both.equilibrium_angles()
    theta = np.r_[-phi, np.linalg.norm(both.p_BCm), load.mass / both.mass]
    cases = {"at rest": np.r_[phi, 0, 0, 0, 0],
             "swing about y": np.r_[phi + [0, np.radians(4)], 0, 0, 0, 0],
             "two-axis swing, twisted": np.r_[phi + np.radians([6, 4]), np.radians(8), 0, 0, 0]}
    weakest = {}
    for name, x0 in cases.items():
        F = _information(x0, theta)
        w, V = np.linalg.eigh(F)
        weakest[name] = w / w.max()
        # Cramer-Rao bounds; a parameter with a component in a null direction has none.
        null = V[:, w / w.max() < 1e-12]
        std = [f"{v:.1e}" if np.abs(null[i]).max(initial=0) < 1e-6 else "none"
               for i, v in enumerate(np.sqrt(np.abs(np.diag(np.linalg.pinv(F, rcond=1e-12)))))]
        print(f"{name}: eigenvalues / largest {np.array2string(w / w.max(), precision=1)}; "
              f"weakest direction (theta1..4) {V[:, 0].round(3)}; Cramer-Rao std (rad, rad, m, "
              f"-) {', '.join(std)}")
    # At rest only the tilt (theta1, theta2) is seen: rank 2.
    assert weakest["at rest"][1] < 1e-12 < weakest["at rest"][2]
    # One swing axis adds one combination of theta3, theta4, barely the other.
    assert weakest["swing about y"][0] < 1e-6 < weakest["swing about y"][1]
    # A twisted two-axis swing identifies all four.
    assert weakest["two-axis swing, twisted"][0] > 1e-5


def test_the_smallest_load_fraction_keeps_the_load_on_the_trolley():
    t = default_trolley()
    box_min, box_max = np.array([-0.4, -0.2, -1.3]), np.array([0.4, 0.1, 0.1])
    rng = np.random.default_rng(3)
    for _ in range(20):
        theta = np.r_[rng.uniform(-0.4, 0.4, 2), rng.uniform(0.3, 1.1), 0.5]
        low = rp.min_load_fraction(theta, t.p_BCm, box_min, box_max)
        for mu, inside in ((low * 1.001, True), (low * 0.999, False)):
            if not 0.0 < mu < 1.0:
                continue
            J, _, c, _ = rp.pivot_inertia(np.r_[theta[:3], mu], t.mass, t.p_BCm, t.I_BP)
            p_BL = (c - (1.0 - mu) * t.p_BCm) / mu
            assert bool(np.all((p_BL >= box_min - 1e-12) & (p_BL <= box_max + 1e-12))) == inside
    # The empty trolley's own centre of mass needs no load at all.
    theta0 = np.r_[-t.equilibrium_angles(), np.linalg.norm(t.p_BCm), 0.5]
    assert rp.min_load_fraction(theta0, t.p_BCm, box_min, box_max) < 1e-6


def _rk4_by_stages(x, S, P, dt, n):
    """step_with_sensitivity written out: RK4 in numpy on the derivative kernel's duals."""
    h = dt / n
    X = np.concatenate([x[:, :, None], S], axis=2)  # (N, 6, 5) duals

    def f(Y):
        return rp._evaluate(np.ascontiguousarray(Y[:, :, 0]),
                            np.ascontiguousarray(Y[:, :, 1:]), P, G)

    for _ in range(n):
        k1 = f(X)
        k2 = f(X + 0.5 * h * k1)
        k3 = f(X + 0.5 * h * k2)
        k4 = f(X + h * k3)
        X = X + h / 6.0 * ((k1 + k4) + 2.0 * (k2 + k3))
    return X[:, :, 0], X[:, :, 1:]


@pytest.mark.parametrize("kernel", ["_sensitivity_kernel", "_sensitivity_kernel_parallel"])
def test_the_rk4_kernel_is_bitwise_rk4_on_the_derivative_kernel(kernel):
    """The kernel's stage loop, blocks and loads/stores against RK4 written out, bit for bit;
    zero S (the filter's), nonzero S, and S with signed zeros."""
    rng = np.random.default_rng(11)
    P = _P(THETA)
    for N, n in ((1, 1), (33, 2), (70, 5)):
        xs = np.array([_random_state(rng) for _ in range(N)])
        xs[::3, 3:] = 0.0  # at rest
        for S in (np.zeros((N, 6, 4)), rng.normal(size=(N, 6, 4)),
                  np.where(rng.random((N, 6, 4)) < 0.5, 0.0, -0.0)):
            x_out, S_out = np.empty((N, 6)), np.empty((N, 6, 4))
            getattr(rp, kernel)(xs, S, P, FRAME_DT / n, n, G, x_out, S_out)
            x_ref, S_ref = _rk4_by_stages(xs, S, P, FRAME_DT, n)
            np.testing.assert_array_equal(x_out.view(np.uint64), x_ref.view(np.uint64))
            np.testing.assert_array_equal(S_out.view(np.uint64), S_ref.view(np.uint64))
