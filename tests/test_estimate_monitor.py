"""The health of the estimate: each check fails on its own fault and passes a healthy stream."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from drake_swing.math.trolley import load_geometry
from drake_swing.scenario import load_scenario
from drake_swing.stations.ur5 import BORE_RADIUS_M, TOOL_FRAME, make_control_plant
from drake_swing.systems.estimate_monitor import (
    REASONS,
    EstimateMonitor,
    HookClearance,
    SafetyConfig,
    describe,
)

T = 0.008
N = 1000


class _Estimate(LeafSystem):
    """A synthetic estimator stream: 35 Hz frames whose fields `faults(t)` may spoil."""

    def __init__(self, faults):
        super().__init__()
        self._faults = faults
        for name, size, fn in (("t_hat", 1, self._t_hat), ("spread", 6, self._spread),
                               ("ess", 1, self._ess), ("camera_health", 6, self._cameras)):
            self.DeclareVectorOutputPort(name, size, fn)

    def _f(self, context):
        return self._faults(context.get_time())

    def _t_hat(self, context, output: BasicVector):
        t = context.get_time()
        stale = self._f(context).get("stale_since")
        t = min(t, stale) if stale is not None else t
        output.SetFromVector([np.floor(t * 35.0) / 35.0 - 0.025])

    def _spread(self, context, output):
        output.SetFromVector(np.radians([self._f(context).get("std_deg", 0.1)] * 3 + [1.0] * 3))

    def _ess(self, context, output):
        output.SetFromVector([self._f(context).get("ess", 0.3) * N])

    def _cameras(self, context, output):
        f = self._f(context)
        # A frame-to-frame wobble, as real scores have.
        score = 1000.0 * (1 + 0.02 * np.sin(context.get_time() * 35.0))
        scores = [score * f.get("ratio_left", 1.0), np.nan if f.get("blackout") else score]
        output.SetFromVector(np.r_[scores, [f.get("repeats", 0), 0],
                                   [f.get("disagreement", 0.4), np.nan if f.get("blackout")
                                    else 0.4]])


def _run(faults, duration=3.0, config=None, q=None, X_WE_reference=None):
    config = SafetyConfig() if config is None else config
    scenario = load_scenario()
    geometry = load_geometry()
    plant = make_control_plant(scenario)
    hook = geometry.hook(scenario.program.hook)
    clearance = HookClearance(hook.q_B, (hook.p_B - hook.q_B) / hook.length, hook.length,
                              BORE_RADIUS_M, geometry.bar_width / np.sqrt(2.0),
                              scenario.program.standoff_m)
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", EstimateMonitor(config, N, 2, T, scenario.trolley.p_WP,
                                                        plant, TOOL_FRAME, clearance))
    source = builder.AddSystem(_Estimate(faults))
    for name in ("t_hat", "spread", "ess", "camera_health"):
        builder.Connect(source.GetOutputPort(name), dut.GetInputPort(name))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = dut.GetMyContextFromRoot(simulator.get_mutable_context())
    dut.GetInputPort("x_now").FixValue(context, np.zeros(6))  # the trolley at phi = 0
    dut.GetInputPort("q_measured").FixValue(
        context, np.radians(scenario.robot.home_q_deg) if q is None else q)
    if X_WE_reference is not None:
        dut.GetInputPort("X_WE_reference").FixValue(context, X_WE_reference)
    rows = []
    for t in np.arange(T, duration, T):
        simulator.AdvanceTo(t)
        rows.append(np.r_[t, dut.GetOutputPort("health").Eval(context)])
    return np.array(rows)


def test_a_healthy_stream_stays_healthy():
    rows = _run(lambda t: {})
    assert np.all(rows[20:, 1] == 1.0), rows[~(rows[:, 1] == 1.0)][:3]
    assert np.all(np.isinf(rows[20:, 7]))  # the tool is at home, not at the hook
    assert np.allclose(rows[20:, 8], 0.4)  # the largest camera disagreement is reported
    assert np.all(np.isnan(rows[:, 9]))  # no reference connected: no tracking error


def test_a_robot_away_from_its_reference_at_the_trolley_fails_the_tracking_check():
    """The tube's mouth at the stand-off T1 (trolley upright at rest), its reference off by
    `off_mm`: unhealthy past max_tracking_error_mm. The same offsets at home, farther than
    tracking_range_m from the hook, are reported but not judged."""
    from pydrake.math import RigidTransform

    from drake_swing.stations.ur5 import tool_pose
    from drake_swing.systems.trajectory_source import hook_poses

    scenario = load_scenario()
    plant = make_control_plant(scenario)
    T1, _ = hook_poses(load_geometry().hook(scenario.program.hook),
                       scenario.program.standoff_m, scenario.program.insertion_m)
    q_T1 = _q_with_mouth_at(plant, scenario, T1, 0.0)
    limit = SafetyConfig().max_tracking_error_mm
    for q in (q_T1, None):  # at the stand-off, at home
        X_WE = tool_pose(plant, np.radians(scenario.robot.home_q_deg) if q is None else q)
        for off_mm in (0.0, 0.9 * limit, 1.1 * limit):
            X = RigidTransform(X_WE.rotation(), X_WE.translation() + [0.0, 0.0, 1e-3 * off_mm])
            rows = _run(lambda t: {}, duration=0.5, q=q, X_WE_reference=X)
            assert rows[-1, 9] == pytest.approx(off_mm, abs=1e-6)
            healthy = q is None or off_mm < limit
            assert rows[-1, 1] == float(healthy), (off_mm, q is None)
            if not healthy:
                assert rows[-1, 2] == 8 and "does not follow" in describe(rows[-1, 1:])
                assert f"tool {off_mm:.1f} mm from it" in describe(rows[-1, 1:])


@pytest.mark.parametrize("fault, code", [
    ({"stale_since": 1.0}, 1), ({"std_deg": 0.8}, 2), ({"ess": 0.001}, 3),
    ({"blackout": True}, 4), ({"repeats": 3}, 5), ({"ratio_left": 0.3}, 6),
    ({"disagreement": 3.0}, 6)])
def test_each_fault_fails_its_check_within_its_threshold(fault, code):
    rows = _run(lambda t: fault if t >= 1.0 else {})
    # Caught on the first update past its threshold (an age or a camera gap: its limit; the
    # disagreement is an average over 0.5 s: 3 e-folds cross 2 in ~0.5 s).
    c = SafetyConfig()
    delay = {"stale_since": c.max_estimate_age_s, "blackout": c.max_camera_gap_s,
             "disagreement": 0.6}.get(next(iter(fault)), 0.0)
    before = rows[(rows[:, 0] > 0.3) & (rows[:, 0] < 1.0)]
    after = rows[rows[:, 0] >= 1.0 + delay + 1.0 / 35.0 + T]
    assert np.all(before[:, 1] == 1.0)
    assert np.all(after[:, 1] == 0.0) and np.all(after[:, 2] == code), REASONS[code]
    first = rows[np.argmax((rows[:, 0] >= 1.0) & (rows[:, 1] == 0.0)), 0]
    assert first - 1.0 <= delay + 1.0 / 35.0 + T, first
    assert REASONS[code] in describe(after[-1, 1:])


def test_a_slowly_falling_score_is_judged_against_the_healthy_level():
    # The running level only follows healthy frames, so a score that halves is still caught.
    rows = _run(lambda t: {"ratio_left": 1.0 if t < 1.0 else max(0.3, 1.0 - (t - 1.0))})
    assert rows[rows[:, 0] > 2.5, 2].tolist() == [6.0] * int((rows[:, 0] > 2.5).sum())


def _q_with_mouth_at(plant, scenario, X_BE, offset_mm: float) -> np.ndarray:
    """Joints that put the tube's mouth at X_BE (trolley at rest, upright), offset_mm along x."""
    from pydrake.multibody.inverse_kinematics import InverseKinematics
    from pydrake.solvers import Solve

    p_WE = X_BE.translation() + np.asarray(scenario.trolley.p_WP) + [offset_mm * 1e-3, 0, 0]
    ik = InverseKinematics(plant)
    ik.AddPositionConstraint(plant.GetFrameByName(TOOL_FRAME), np.zeros(3),
                             plant.world_frame(), p_WE - 1e-5, p_WE + 1e-5)
    prog = ik.get_mutable_prog()
    prog.SetInitialGuess(ik.q(), np.radians(scenario.robot.home_q_deg))
    result = Solve(prog)
    assert result.is_success()
    return result.GetSolution(ik.q())


def test_the_clearance_check_watches_the_tube_around_the_hook():
    from drake_swing.systems.trajectory_source import hook_poses

    scenario = load_scenario()
    geometry = load_geometry()
    hook = geometry.hook(scenario.program.hook)
    plant = make_control_plant(scenario)
    # The tube on the hook axis, half-way in: 11 - 5.66 mm of clearance; 3 mm off: 2.34 mm;
    # 0.2 m beside the hook within its axial range (a turned trolley can put home there): not
    # at the hook, no clearance to judge.
    _, T2 = hook_poses(hook, scenario.program.standoff_m, 0.02)
    results = [_run(lambda t: {}, duration=0.5, q=_q_with_mouth_at(plant, scenario, T2, mm))[-1, 7]
               for mm in (0.0, 3.0, 200.0)]
    half_diagonal = 1e3 * geometry.bar_width / np.sqrt(2.0)
    assert results[0] == pytest.approx(11.0 - half_diagonal, abs=0.05)
    assert results[1] == pytest.approx(11.0 - half_diagonal - 3.0, abs=0.05)
    assert results[2] == np.inf
    rows = _run(lambda t: {}, duration=0.5, q=_q_with_mouth_at(plant, scenario, T2, 3.0),
                config=SafetyConfig(min_clearance_mm=3.0))
    assert rows[-1, 1] == 0.0 and rows[-1, 2] == 7


def test_an_estimate_is_stale_sooner_with_the_tube_at_the_hook():
    """The same stale stream (no new frame after 1 s) fails the at-hook age limit with the
    mouth on the hook, within one update of the age passing it, and at home stays healthy
    until a general limit (the camera gap, 0.25 s, comes before the 0.3 s age)."""
    from drake_swing.systems.trajectory_source import hook_poses

    scenario = load_scenario()
    plant = make_control_plant(scenario)
    _, T2 = hook_poses(load_geometry().hook(scenario.program.hook),
                       scenario.program.standoff_m, 0.02)
    c = SafetyConfig()
    limit = c.max_estimate_age_at_hook_s
    assert limit < min(c.max_estimate_age_s, c.max_camera_gap_s)
    stale = lambda t: {"stale_since": 1.0} if t >= 1.0 else {}  # noqa: E731
    rows = {where: _run(stale, duration=1.6, q=q) for where, q in
            (("hook", _q_with_mouth_at(plant, scenario, T2, 0.0)), ("home", None))}
    for where, r in rows.items():
        assert np.all(r[(r[:, 0] > 0.3) & (r[:, 0] < 1.0), 1] == 1.0), where
    first = rows["hook"][rows["hook"][:, 1] == 0.0][0]
    assert first[2] == 1 and "estimate age" in describe(first[1:])
    assert limit < first[3] <= limit + T + 1e-9, first[3]
    home = rows["home"]
    assert np.all(home[home[:, 3] <= min(c.max_estimate_age_s, c.max_camera_gap_s) - T, 1]
                  == 1.0)
    assert np.any(home[:, 1] == 0.0)  # and then it fails there too


def test_bad_configuration_names_the_field():
    with pytest.raises(ValueError, match="min_score_ratio"):
        SafetyConfig(min_score_ratio=1.5).validate()
    with pytest.raises(ValueError, match="max_repeated_frames"):
        SafetyConfig(max_repeated_frames=0).validate()
    with pytest.raises(ValueError, match="max_estimate_age_at_hook_s"):
        SafetyConfig(max_estimate_age_at_hook_s=0.0).validate()
