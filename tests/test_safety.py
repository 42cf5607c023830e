"""Faults in the closed loop end `loaded` or `aborted`, never in contact, on short runs.

The paper's moving experiment on 256 x 192 images with a short program (tracking from 3 s,
approach 3 s, insertion 6-9 s, hold 1 s, unload 10-13 s). Small images track a few millimetres
worse than the paper's, so the clearance margin of the health check is 1 mm here.
"""

import numpy as np
import pytest

from drake_swing.apps.simulate import EXPERIMENTS, run_experiment
from drake_swing.scenario import load_scenario
from drake_swing.systems.command_limits import CommandLimits
from drake_swing.systems.estimate_monitor import HEALTH_TRACKING_MM, SafetyConfig
from drake_swing.testing.support import small_cameras

pytestmark = pytest.mark.slow  # closed-loop runs

# The program starts once theta has been learned: the estimator's acquisition (2.5 s) and
# 2.5 s of ascent; then approach 3 s (insertion from START_S + 3 s), move 3 s, hold 1 s. The
# paper's point mass: on these 256 x 192 images the rigid body's posterior spread crosses the
# 0.5 deg limit 1.5 s after the go with no fault at all (first abort at 6.536 s in four of the
# runs), hiding the reaction to the fault; the fault sweeps run the rigid body at 1024 x 768.
START_S = 5.0
SHORT = small_cameras(256, 192) + f"""
estimator: {{model: point_mass, cutoff_s: {START_S}, num_particles: 500}}
program: {{start_s: {START_S}, t_approach_s: 3.0, t_move_s: 3.0, t_hold_s: 1.0}}
safety: {{min_clearance_mm: 1.0}}
"""
BLACKOUT_S, FREEZE_S, SPIKE_S = START_S + 4.0, START_S + 2.0, START_S + 4.5
NO_GO_S = START_S + 2.0  # go_timeout_s below
FAULTS = {
    "blackout_during_insertion":
        f"camera_faults: [{{camera: all, start_s: {BLACKOUT_S}, duration_s: 2.0, "
        f"kind: blackout}}]",
    "one_camera_blacked_out_2s":
        f"camera_faults: [{{camera: camera_right, start_s: {FREEZE_S}, duration_s: 2.0, "
        f"kind: blackout}}]",
    "one_camera_frozen_2s":
        f"camera_faults: [{{camera: camera_left, start_s: {FREEZE_S}, duration_s: 2.0, "
        f"kind: freeze}}]",
    "latency_spike_200ms":
        f"camera_faults: [{{camera: all, start_s: {SPIKE_S}, duration_s: 0.5, kind: delay, "
        f"delay_s: 0.2}}]",
    "calibration_5mm_0p3deg_off":
        "estimator: {camera_errors: [{camera: camera_left, p_error_m: [0.005, 0.0, 0.0], "
        "rpy_error_deg: [0.0, 0.3, 0.0]}]}",
    "drops_30_percent": "camera_timing: {drop_probability: 0.3}",
    "no_images_before_the_go":
        "camera_faults: [{camera: all, start_s: 0.0, duration_s: 20.0, kind: blackout}]\n"
        "safety: {min_clearance_mm: 1.0, go_timeout_s: 2.0}",
}


@pytest.fixture(scope="module", params=sorted(FAULTS))
def faulty_run(request):
    scenario = load_scenario(EXPERIMENTS["moving"], SHORT + FAULTS[request.param])
    metrics, log = run_experiment("moving", scenario, None, progress=False,
                                  record_meshcat=False)
    return request.param, metrics, log


def _first_abort(m) -> tuple[float | None, str]:
    """The first abort of the run: a retried one, else the final one (None, "": none)."""
    if m.retried_aborts:
        return m.retried_aborts[0]["time_s"], m.retried_aborts[0]["reason"]
    return m.abort_time_s, m.abort_reason


def test_a_fault_never_ends_in_contact_or_a_refused_command(faulty_run):
    name, m, log = faulty_run
    t, reason = _first_abort(m)
    print(f"{name}: {m.outcome} after {m.retries} retries; first abort at {t} s ({reason}); "
          f"retreat clearance {m.retreat_clearance_mm} mm")
    assert not m.contact
    assert m.outcome in ("loaded", "aborted")
    assert "protective stop" not in m.abort_reason  # no command the UR5 would refuse
    # The tracking check is wired in the station: the monitor reads the reference every update.
    assert np.isfinite(log["health"][:, HEALTH_TRACKING_MM]).all()
    assert m.max_tracking_error_mm is not None
    retreats = len(m.retried_aborts) + m.abort_reason.startswith("abort and retreat")
    assert 0 <= m.round_homes <= retreats


def test_the_reaction_is_the_abort_the_fault_calls_for(faulty_run):
    name, m, log = faulty_run
    health = log["health"]
    m_abort_time_s, m_abort_reason = _first_abort(m)
    if name == "blackout_during_insertion":
        # Without images the posterior spreads; whichever fails first, the spread or the
        # camera gap (max_camera_gap_s after the last image), the program turns on the next
        # update.
        assert "posterior spread" in m_abort_reason or "no image" in m_abort_reason
        failed = log["t"][np.argmax((log["t"] >= BLACKOUT_S) & (health[:, 0] == 0.0))]
        assert m_abort_time_s - failed <= 1.0 / 35.0
        assert m_abort_time_s - BLACKOUT_S <= SafetyConfig().max_camera_gap_s + 2 * 0.008 + 1e-9
        # Out of the hook along its axis: the tube clears every bar by at least 3 mm.
        assert m.retreat_clearance_mm is not None and m.retreat_clearance_mm >= 3.0
        # The trolley of the moving experiment faces the robot: the way home is open at once
        # (the blend home starts at the first update back at the approach's start pose).
        assert m.home_wait_s is not None and m.home_wait_s < 0.008 + 1e-9
        assert m.retries == 1  # the cameras come back: the program starts again
    elif name == "latency_spike_200ms":
        # Frames 0.2 s late leave the estimate 0.2 s plus a frame old: with the tube at the
        # hook that fails max_estimate_age_at_hook_s (0.15 s) before the camera gap (0.25 s)
        # would, within one update of the age passing it (the last frame in time was
        # acquired a camera latency, 25 ms, and up to a frame before the spike).
        assert "stale" in m_abort_reason
        c = SafetyConfig()
        # The sample at the abort holds the health the program's update then read.
        k = np.flatnonzero(log["t"] >= m_abort_time_s - 1e-9)[0]
        assert c.max_estimate_age_at_hook_s < health[k, 2] <= c.max_estimate_age_at_hook_s \
            + 0.008 + 1e-9, health[k, 2]
        assert SPIKE_S < m_abort_time_s <= SPIKE_S + c.max_estimate_age_at_hook_s + 0.016
        # Out of the hook on a prediction over frames 0.2 s late: the learned dynamics keep
        # it within the goal (2.85 mm with theta3 frozen at the cut-off, README "Safety").
        assert m.retreat_clearance_mm is not None and m.retreat_clearance_mm >= 3.0
        assert m.retries == 1
    elif name == "drops_30_percent":
        assert m.outcome == "loaded", m_abort_reason  # 8 missing in a row is rare
    elif name == "calibration_5mm_0p3deg_off":
        # The cameras disagree from the first frames: the robot never leaves home.
        assert m_abort_reason.startswith("no go") and m.outcome == "aborted"
        assert "disagrees" in m_abort_reason and not log["step4"].any() and m.retries == 0
    elif name == "one_camera_blacked_out_2s":
        # The other camera keeps the estimate fresh; the dark one's gap fails its own check.
        assert "a camera delivers no image" in m_abort_reason
        late = m_abort_time_s - (FREEZE_S + SafetyConfig().max_camera_gap_s)
        assert -1.0 / 35.0 <= late <= 1.0 / 35.0 + 0.016
        assert m.retries == 1
    elif name == "one_camera_frozen_2s":
        assert "repeats its image" in m_abort_reason
        # two repeats, then the update
        assert FREEZE_S < m_abort_time_s < FREEZE_S + 3.0 / 35.0 + 0.01
        assert m.retries == 1
    else:
        assert m_abort_reason.startswith("no go") and m.outcome == "aborted"
        assert m.retries == 0  # a no-go has waited its timeout: not retried
        assert NO_GO_S <= m_abort_time_s <= NO_GO_S + 0.016
        # The robot never left home: no step 4, no retreat.
        assert not log["step4"].any() and m.retreat_clearance_mm is None
        # The trolley faced the robot the whole go window (what no-go was not about).
        assert m.approach_open_s == pytest.approx(2.0, abs=0.02)


def test_the_simulated_controller_checks_what_the_live_driver_checks():
    """The same run with a controller that accepts only 5 rad/s^2: a protective stop, named."""
    from drake_swing.stations.loading_station import simulated_station

    scenario = load_scenario(EXPERIMENTS["moving"], SHORT)
    world, station, simulator = simulated_station(scenario)
    servo = world.servo
    servo._limits = CommandLimits(acceleration_limit_rad_s2=(5.0,) * 6)  # a stricter robot
    simulator.AdvanceTo(START_S + 2.0)
    reason = servo.stop_reason(servo.GetMyContextFromRoot(simulator.get_context()))
    assert reason is not None and "acceleration limit" in reason
