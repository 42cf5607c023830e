"""The particle-filter estimator on frames rendered by the simulated world (issue: estimator).

The convergence tests run the world (robot at home, trolley at rest with a load / swinging) with
the estimator as the system under test, on the full 1024 x 768 cameras.
"""

import dataclasses
import os
import threading
import time

import numpy as np
import pytest
from pydrake.systems.framework import EventStatus

from drake_swing.apps.simulate import EXPERIMENTS, theta_true
from drake_swing.scenario import load_scenario
from drake_swing.stations.simulated_world import build_world
from drake_swing.systems.camera_source import CameraFrame
from drake_swing.systems.estimator import (
    EstimatorSetup,
    EstimatorState,
    ParticleFilterEstimator,
    _freeze_theta,
    _same_image,
    estimator_step,
)
from drake_swing.testing.estimator_run import run_estimator
from drake_swing.testing.support import hard_timeout

pytestmark = pytest.mark.slow  # filters rendered frames


def _setup(scenario, world):
    return EstimatorSetup.create(scenario.estimator, world.geometry.segments_B,
                                 scenario.trolley.p_WP,
                                 [world.cameras[c.name] for c in scenario.cameras],
                                 scenario.random_seed)


def _run(experiment: str, duration: float) -> dict:
    # The paper's model: theta3 is its equivalent length (the rigid body's tracking is in
    # tests/test_rigid_tracking.py).
    scenario = load_scenario(EXPERIMENTS[experiment],
                             f"estimator: {{model: point_mass, cutoff_s: {duration}}}")
    run = run_estimator(scenario, duration)
    states = [s for s in run.states if s.filter is not None]
    run.states = states
    return {"t": run.t, "x_hat": np.array([s.x_hat for s in states]),
            "theta": np.array([s.filter.theta for s in states])[:, :3],
            "truth": run.truth_at_frames(), "theta_true": theta_true(run.world, scenario),
            "ms": np.array([s.compute_ms for s in states])}


@pytest.fixture(scope="module")
def stationary():
    return _run("stationary", 10.0)


@pytest.fixture(scope="module")
def moving():
    return _run("moving", 20.0)


def _rmse_deg(run, after):
    m = run["t"] > after
    return np.degrees(np.sqrt(np.mean((run["x_hat"][m, :3] - run["truth"][m, :3]) ** 2, 0)))


def test_stationary_offsets_within_0p1_deg_in_10_s(stationary):
    theta, truth = stationary["theta"][-1], stationary["theta_true"]
    error_deg = np.degrees(np.abs(theta[:2] - truth[:2]))
    print(f"theta1, theta2 error {error_deg.round(4)} deg; angle RMSE after 5 s "
          f"{_rmse_deg(stationary, 5.0).round(4)} deg")
    assert np.all(error_deg < 0.1)
    assert np.all(_rmse_deg(stationary, 5.0)[:2] < 0.1)


def test_moving_length_within_2_percent_in_20_s(moving):
    theta3, L_eq = moving["theta"][-1, 2], moving["theta_true"][2]
    print(f"theta3 {theta3:.4f} m vs L_eq {L_eq:.4f} m ({100 * (theta3 / L_eq - 1):+.2f} %); "
          f"angle RMSE after 10 s {_rmse_deg(moving, 10.0).round(4)} deg")
    assert abs(theta3 / L_eq - 1.0) < 0.02
    assert np.all(_rmse_deg(moving, 10.0)[:2] < 0.2)


def test_every_frame_is_processed_once(moving):
    assert np.all(np.diff(moving["t"]) > 0)
    assert 20.0 * 35 * 0.95 < len(moving["t"]) <= 20.0 * 35 + 2


MODELS = ("point_mass", "rigid_body")


def _synthetic(model="point_mass"):
    scenario = load_scenario(scenario_text=f"estimator: {{num_particles: 200, init_rounds: 0, "
                                           f"model: {model}}}")
    world = build_world(scenario)
    return scenario, _setup(scenario, world)


@pytest.mark.parametrize("model", MODELS)
def test_the_acquisition_sets_the_tilt_it_saw_then_hands_over(model):
    """For acquisition_s the filter runs with the acquisition's rate noise and theta frozen;
    at its end theta1, theta2 are the window's rest tilt, the score restarts at zero and the
    model's own noise takes over (module docstring, Acquisition)."""
    scenario, setup = _synthetic(model)
    names = ("camera_left", "camera_right")
    dt = 1.0 / 35.0
    state = estimator_step(setup, EstimatorState(), CameraFrame(0, 0.0, 0.01, names,
                                                                (None, None)))
    theta0 = state.filter.theta.copy()
    k = 0
    while state.acquiring:
        k += 1
        before = state
        state = estimator_step(setup, state, CameraFrame(k, k * dt, k * dt + 0.01, names,
                                                         (None, None)))
        if state.acquiring:
            np.testing.assert_array_equal(state.filter.theta, theta0)
    acquisition_s = setup.config.acquisition_s
    assert acquisition_s <= k * dt < acquisition_s + dt + 1e-9
    tilt = state.rest.tilt()
    np.testing.assert_allclose(state.filter.theta[:2], tilt)
    np.testing.assert_array_equal(state.filter.theta[2:3], theta0[2:3])
    assert not np.any(state.filter.alpha)
    # The rates spread by the acquisition's noise before the hand-over (8 deg/s), by the
    # model's after (1 or 2 deg/s about x).
    def rate_noise(s):
        """std of the rate about x after a step, less the noise-free step (no images: equal
        weights, no resampling, each particle its own ancestor)."""
        after = estimator_step(setup, s, CameraFrame(s.last_seq + 1, s.t_frame + dt,
                                                     s.t_frame + dt + 0.01, names, (None, None)))
        free = setup.dynamics.step(s.filter.particles, s.filter.theta, dt,
                                   setup.dynamics.default_substeps)
        return np.degrees(np.std(after.filter.particles[:, 3] - free[:, 3]))

    acquiring, tracking = rate_noise(before), rate_noise(state)
    np.testing.assert_allclose(acquiring, setup.config.acquisition_rate_noise_deg_s[0], rtol=0.2)
    np.testing.assert_allclose(tracking, setup.config.rate_noise_deg_s[0], rtol=0.2)


@pytest.mark.parametrize("model", MODELS)
def test_a_frame_without_images_only_propagates(model):
    scenario, setup = _synthetic(model)
    empty = CameraFrame(0, 0.0, 0.01, ("camera_left", "camera_right"), (None, None))
    state = estimator_step(setup, EstimatorState(), empty)
    spread0 = state.spread.copy()
    state = estimator_step(setup, state, dataclasses.replace(empty, seq=1, t_acquired=0.0286))
    # No information: the weights stay uniform and the cloud only spreads.
    assert state.ess == pytest.approx(200.0)
    assert np.all(state.spread[:3] >= spread0[:3] * 0.95)


def test_an_image_that_repeats_the_previous_one_is_not_fused():
    """A frozen camera delivers its last image again: the step is the one without it (same
    random stream), and the repeat is counted for the health of the estimate."""
    scenario, setup = _synthetic()
    names = ("camera_left", "camera_right")
    cam = scenario.cameras[0]
    image = np.random.default_rng(3).integers(0, 255, (cam.height, cam.width), dtype=np.uint8)
    first = CameraFrame(0, 0.0, 0.01, names, (image, None))
    state = estimator_step(setup, EstimatorState(), first)
    again = estimator_step(setup, state, dataclasses.replace(
        first, seq=1, t_acquired=0.0286, images=(image.copy(), None)))
    without = estimator_step(setup, state, dataclasses.replace(
        first, seq=1, t_acquired=0.0286, images=(None, None)))
    for field in ("particles", "log_weights"):
        np.testing.assert_array_equal(getattr(again.filter, field),
                                      getattr(without.filter, field))
    assert again.camera_repeats[0] == 1
    # A fresh image (one pixel differs where the comparison looks) is fused.
    fresh = image.copy()
    fresh.reshape(-1)[0] ^= 1
    moved = estimator_step(setup, state, dataclasses.replace(
        first, seq=1, t_acquired=0.0286, images=(fresh, None)))
    assert moved.camera_repeats[0] == 0
    assert not np.array_equal(moved.filter.log_weights, without.filter.log_weights)


def test_a_repeat_is_told_on_every_61st_pixel_the_first_of_them_first():
    image = np.random.default_rng(5).integers(0, 255, (768, 1024), dtype=np.uint8)
    assert _same_image(image, image.copy())
    for at, same in ((0, False), (61 * 500, False), (61 * 500 + 1, True)):  # 61 k: compared
        other = image.copy()
        other.reshape(-1)[at] ^= 1
        assert _same_image(image, other) == same
    assert not _same_image(image, image[:, :-1].copy())


def test_the_camera_health_is_each_image_alone_scoring_the_estimate_and_a_subsample():
    """camera_health takes the subsample's per-camera contrast from the step's own scoring
    (estimator._Observe): the same numbers as scoring x_hat and every 2nd particle (300 // 128)
    with each camera's image alone, as it did before."""
    scenario = load_scenario(EXPERIMENTS["moving"], "estimator: {num_particles: 300}")
    setup = _setup(scenario, build_world(scenario))
    run = run_estimator(scenario, 0.2, setup)
    temperature = setup.observation.config.temperature
    assert len(run.states) >= 5
    for s in run.states:
        prepared = setup.observation.prepare(s.camera_images)
        candidates = np.vstack([s.x_hat[None, :3], s.filter.particles[::2, :3]])
        for c in range(2):
            alone = tuple(image if i == c else None for i, image in enumerate(prepared))
            score, seen = setup.observation.contrast(candidates, alone)
            assert seen[0] > 0 and s.camera_score[c] == score[0]
            assert s.camera_disagreement[c] == (np.max(score) - score[0]) / temperature


@pytest.mark.parametrize("model, average_s", [("point_mass", 0.0), ("point_mass", 0.3),
                                              ("rigid_body", 0.3), ("point_mass", 0.7)])
def test_theta1_theta2_are_frozen_at_the_mean_of_their_last_iterates(model, average_s):
    """At the first frame after the cut-off theta1, theta2 become the mean of their learning
    iterates over the last theta_average_s (0: the last iterate stays, the paper's; 0.7 s
    reaches back into the acquisition, whose frames do not count); theta3 keeps its last
    iterate (theta4 too, unless the load must be kept on the trolley), and with
    dynamics_learning_s 0 nothing moves after (module docstring, The cut-off)."""
    scenario = load_scenario(scenario_text=(
        f"estimator: {{num_particles: 200, init_rounds: 0, model: {model}, "
        f"acquisition_s: 0.2, cutoff_s: 0.8, theta_average_s: {average_s}, "
        f"dynamics_learning_s: 0.0}}"))
    setup = _setup(scenario, build_world(scenario))
    cam, names = scenario.cameras[0], ("camera_left", "camera_right")
    rng = np.random.default_rng(5)
    state, iterates, frozen = EstimatorState(), [], None
    for k in range(40):
        t = k / 35.0
        image = rng.integers(0, 255, (cam.height, cam.width), dtype=np.uint8)
        learning = state.filter is not None and not state.acquiring and t <= 0.8
        state = estimator_step(setup, state, CameraFrame(k, t, t + 0.01, names, (image, None)))
        if t <= 0.8:
            last = state.filter.theta.copy()
            if learning and t > 0.8 - average_s:
                iterates.append(last[:2])
        elif frozen is None:
            frozen = state.filter.theta.copy()
    assert np.ptp(np.array(iterates), axis=0).min() > 0 if average_s else not iterates
    assert average_s < 0.6 or len(iterates) < average_s * 35  # the acquisition left out
    expected = last.copy()
    if average_s:
        expected[:2] = np.mean(iterates, axis=0)
        assert np.all(np.abs(expected[:2] - last[:2]) > 1e-9)  # the mean is not the last
        if model == "rigid_body":
            expected = setup._keep_load_on_trolley(expected)
    np.testing.assert_allclose(frozen[:2], expected[:2], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(frozen[2:], expected[2:])
    np.testing.assert_array_equal(state.filter.theta, frozen)


@pytest.mark.parametrize("model", MODELS)
def test_the_dynamics_keep_learning_after_the_cut_off_for_dynamics_learning_s(model):
    """After the cut-off theta1, theta2 stay where it froze them while theta3 (and theta4)
    go on with eq. 7 for dynamics_learning_s, then stop (module docstring)."""
    scenario = load_scenario(scenario_text=(
        f"estimator: {{num_particles: 200, init_rounds: 0, model: {model}, "
        f"acquisition_s: 0.2, cutoff_s: 0.5, dynamics_learning_s: 0.4}}"))
    setup = _setup(scenario, build_world(scenario))
    state, thetas = EstimatorState(), {}
    for frame in _frames(scenario, 45):
        state = estimator_step(setup, state, frame)
        thetas[frame.t_acquired] = state.filter.theta.copy()
    after = np.array([th for t, th in thetas.items() if 0.5 < t <= 0.9])
    late = np.array([th for t, th in thetas.items() if t > 0.9])
    assert (np.ptp(after[:, :2], axis=0) == 0).all()  # theta1, theta2 held
    assert (np.ptp(after[:, 2:], axis=0) > 0).all()  # theta3 (and theta4) still learning
    np.testing.assert_array_equal(late, np.broadcast_to(after[-1], late.shape))


def test_a_mean_of_iterates_on_a_bound_is_frozen_on_it():
    """Six iterates at theta_max average to one rounding step past it; the frozen theta is on
    the bound, so the ascent after the cut-off accepts it."""
    scenario, setup = _synthetic()
    upper = setup.theta_bounds[1]
    state = estimator_step(setup, EstimatorState(), CameraFrame(
        0, 0.0, 0.01, ("camera_left", "camera_right"), (None, None)))
    total = np.zeros(2)
    for _ in range(6):
        total = total + upper[:2]
    assert (total / 6 > upper[:2]).any()
    theta = np.r_[upper[:2], state.filter.theta[2:]]
    state = dataclasses.replace(state, filter=dataclasses.replace(state.filter, theta=theta),
                                theta_sum=total, theta_count=6)
    frozen = _freeze_theta(setup, state).filter.theta
    np.testing.assert_array_equal(frozen[:2], upper[:2])


def test_frames_out_of_order_and_gaps():
    scenario, setup = _synthetic()
    empty = CameraFrame(0, 0.0, 0.01, ("camera_left", "camera_right"), (None, None))
    state = estimator_step(setup, EstimatorState(), empty)
    state = estimator_step(setup, state, dataclasses.replace(empty, seq=3, t_acquired=0.1))
    assert state.skipped == 2 and state.processed == 2
    with pytest.raises(ValueError, match="not after the previous one"):
        estimator_step(setup, state, dataclasses.replace(empty, seq=4, t_acquired=0.1))


@pytest.mark.parametrize("model", MODELS)
def test_outputs_before_the_first_frame(model):
    scenario, setup = _synthetic(model)
    dut = ParticleFilterEstimator(setup, 0.001)
    context = dut.CreateDefaultContext()
    dut.get_input_port(0).FixValue(context, None)
    assert np.isnan(dut.GetOutputPort("t_hat").Eval(context)[0])
    # The port carries four numbers for both models; theta4 = 1 is the point mass.
    theta = dut.GetOutputPort("theta").Eval(context)
    np.testing.assert_allclose(theta[:3], setup.theta_initial[:3])
    assert (theta[3] == 1.0) == (model == "point_mass")
    assert setup.theta_initial.size == (3 if model == "point_mass" else 4)


# ---------------------------------------------------------------- in the background (live run)

NAMES = ("camera_left", "camera_right")


def _frames(scenario, count: int) -> list[CameraFrame]:
    rng = np.random.default_rng(11)
    cam = scenario.cameras[0]
    return [CameraFrame(k, k / 35.0, k / 35.0 + 0.025, NAMES, (rng.integers(
        0, 255, (cam.height, cam.width), dtype=np.uint8), None)) for k in range(count)]


def _poll(dut, context, frame) -> None:
    dut.get_input_port(0).FixValue(context, frame)
    dut._poll(context, context.get_mutable_state())  # noqa: SLF001  (one poll, no Simulator)


def _poll_until(dut, context, frame, seq: int) -> None:
    """Polls with `frame` until the step of frame `seq` is in the Context."""
    with hard_timeout(60.0):
        while dut.estimator_state(context).last_seq != seq:
            _poll(dut, context, frame)
            time.sleep(0.001)


@pytest.fixture()
def held(monkeypatch):
    """Background steps wait for `release` before they run."""
    import drake_swing.systems.estimator as module

    release = threading.Event()
    step = module.estimator_step

    def held_step(*args):
        assert release.wait(30.0)
        return step(*args)

    monkeypatch.setattr(module, "estimator_step", held_step)
    return release


def test_the_background_step_gives_the_polled_estimates():
    scenario, setup = _synthetic()
    frames = _frames(scenario, 4)
    polled, dut = ParticleFilterEstimator(setup, 0.001), ParticleFilterEstimator(
        setup, 0.001, background=True)
    pc, bc = polled.CreateDefaultContext(), dut.CreateDefaultContext()
    try:
        for frame in frames:
            _poll(polled, pc, frame)
            _poll_until(dut, bc, frame, frame.seq)
            got, want = dut.estimator_state(bc), polled.estimator_state(pc)
            for field in ("particles", "log_weights", "theta", "alpha"):
                np.testing.assert_array_equal(getattr(got.filter, field),
                                              getattr(want.filter, field))
            np.testing.assert_array_equal(dut.GetOutputPort("x_hat").Eval(bc),
                                          polled.GetOutputPort("x_hat").Eval(pc))
    finally:
        dut.close()


def test_a_frame_that_comes_while_a_step_runs_waits_and_only_the_newest_is_taken(held):
    scenario, setup = _synthetic()
    f0, f1, f2 = _frames(scenario, 3)
    dut = ParticleFilterEstimator(setup, 0.001, background=True)
    context = dut.CreateDefaultContext()
    try:
        _poll(dut, context, f0)  # starts frame 0's step
        _poll(dut, context, f1)  # busy: frame 1 waits
        assert dut.estimator_state(context).last_seq == -1  # nothing published yet
        held.set()
        _poll_until(dut, context, f2, 0)  # frame 0's result; frame 2 is the newest now
        _poll_until(dut, context, f2, 2)
        state = dut.estimator_state(context)
        assert state.processed == 2 and state.skipped == 1
    finally:
        held.set()
        dut.close()


def _status(dut, context, frame):
    dut.get_input_port(0).FixValue(context, frame)
    return dut._poll(context, context.get_mutable_state()).severity()  # noqa: SLF001


@pytest.mark.parametrize("background", [False, True])
def test_a_poll_that_changes_nothing_says_so(held, background):
    """Issue 14: a poll without a new frame (or result) returns DidNothing, so Drake leaves the
    state unwritten and the outputs cached; one that takes a frame (or a result) Succeeded."""
    scenario, setup = _synthetic()
    f0, f1 = _frames(scenario, 2)
    dut = ParticleFilterEstimator(setup, 0.001, background=background)
    context = dut.CreateDefaultContext()
    nothing, done = EventStatus.Severity.kDidNothing, EventStatus.Severity.kSucceeded
    if not background:
        held.set()  # the step runs in the poll
    try:
        # Polled: the step is in the state at once. Background: the poll starts it, and the
        # state changes only at the poll that takes the result.
        assert _status(dut, context, f0) == (nothing if background else done)
        if background:
            held.set()
            _poll_until(dut, context, f0, 0)
        assert _status(dut, context, f0) == nothing  # the same frame again
        assert dut.estimator_state(context).last_seq == 0
        assert _status(dut, context, f1) == (nothing if background else done)
    finally:
        held.set()
        dut.close()


def test_a_step_started_from_another_contexts_state_is_dropped(held):
    scenario, setup = _synthetic()
    (f0,) = _frames(scenario, 1)
    dut = ParticleFilterEstimator(setup, 0.001, background=True)
    a, b = dut.CreateDefaultContext(), dut.CreateDefaultContext()
    b_state = dut.estimator_state(b)
    try:
        _poll(dut, a, f0)  # a step from a's state
        held.set()
        with hard_timeout(60.0):
            while not dut._background._job[2].done():  # noqa: SLF001
                time.sleep(0.001)
        _poll(dut, b, None)  # b (no new frame) must not take a's result
        assert dut.estimator_state(b) is b_state
        _poll_until(dut, a, f0, 0)  # a starts again and gets its own
    finally:
        dut.close()


def test_a_background_steps_error_is_raised_in_a_poll():
    scenario, setup = _synthetic()
    f0, f1 = _frames(scenario, 2)
    dut = ParticleFilterEstimator(setup, 0.001, background=True)
    context = dut.CreateDefaultContext()
    try:
        _poll_until(dut, context, f0, 0)
        late = dataclasses.replace(f1, t_acquired=f0.t_acquired)  # not after frame 0
        with hard_timeout(60.0), pytest.raises(ValueError, match="not after the previous one"):
            while True:
                _poll(dut, context, late)
                time.sleep(0.001)
    finally:
        dut.close()


def test_the_background_worker_runs_just_below_its_real_time_poll_thread():
    scenario, setup = _synthetic()
    (f0,) = _frames(scenario, 1)
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except PermissionError:
        pytest.skip("real-time scheduling not permitted here")
    dut = ParticleFilterEstimator(setup, 0.001, background=True)
    context = dut.CreateDefaultContext()
    try:
        _poll(dut, context, f0)  # the worker starts from this (real-time) thread
    finally:
        os.sched_setscheduler(0, *before)
    try:
        _poll_until(dut, context, f0, 0)
        worker = dut._background._executor  # noqa: SLF001

        def scheduling():
            return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority

        assert worker.submit(scheduling).result() == (os.SCHED_FIFO, 10 - 5)
    finally:
        dut.close()
