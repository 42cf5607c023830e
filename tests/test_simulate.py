"""The main job: metrics, logs and plots of the paper's experiments (tiny, fast version)."""

import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_swing.apps.cli import main
from drake_swing.apps.simulate import _ContactLog, _Contacts, settle_time
from drake_swing.scenario import load_scenario
from drake_swing.stations.simulated_world import build_world
from drake_swing.testing.support import small_cameras

pytestmark = pytest.mark.slow  # runs the main job on small images

# The paper's point mass: on 256 x 192 images the rigid body's posterior spread crosses the
# 0.5 deg limit right after the go (test_safety.py), and with the 5x faster retreat its retry
# came early enough to abort before step 4 too; these tests are about the outputs.
TINY = small_cameras(256, 192) + """
estimator: {model: point_mass, cutoff_s: 2.0, acquisition_s: 1.0, num_particles: 300}
program: {start_s: 2.0, t_approach_s: 2.0, t_move_s: 1.5, t_hold_s: 0.5}
"""


def test_settle_time():
    t = np.arange(10.0)
    estimate = np.array([5, 3, 2, 0.5, 0.05, -0.05, 0.02, 0.0, 0.01, 0.0])
    assert settle_time(t, estimate, 0.0, 0.1) == 4.0
    assert settle_time(t, np.zeros(10), 0.0, 0.1) == 0.0
    assert settle_time(t, np.r_[np.zeros(9), 1.0], 0.0, 0.1) is None


def test_contact_query_names_the_robot_and_trolley_geometries():
    """From the plant's contact results after a step: those of the configuration it stepped
    from, the same pairs and depths as a geometry query there."""
    scenario = load_scenario(scenario_text=small_cameras(128, 96))
    world = build_world(scenario)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, scenario)
    world.diagram.GetInputPort("q_desired").FixValue(context, np.radians(
        scenario.robot.home_q_deg))
    plant_context = world.plant.GetMyMutableContextFromRoot(context)
    query = world.diagram.GetOutputPort("query_object")
    contact_results = world.plant.get_contact_results_output_port()
    contacts = _Contacts(world)
    simulator = Simulator(world.diagram, context)

    def deepest_after_a_step():
        simulator.AdvanceTo(context.get_time() + scenario.simulation.time_step_s)
        return contacts.deepest_penetration(contact_results.Eval(plant_context),
                                            lambda: query.Eval(context).inspector())

    world.plant.SetPositions(plant_context, world.trolley, np.zeros(3))
    assert deepest_after_a_step() is None  # robot at home
    # Tilted 30 deg about x, the trolley's bottom bar swings into the robot's shoulder.
    world.plant.SetPositions(plant_context, world.trolley, np.radians([-30.0, 0.0, 0.0]))
    pairs = query.Eval(context).ComputePointPairPenetration()
    depth, robot, trolley = deepest_after_a_step()
    assert depth == max(p.depth for p in pairs if {p.id_A, p.id_B} & contacts.robot
                        and {p.id_A, p.id_B} & contacts.trolley)
    assert (robot, trolley) == ("ur5::shoulder_link/Cylinder_1",
                                "trolley::trolley/bottom_collision")
    assert 0.02 < depth < 0.05


def test_contact_log_makes_an_event_of_each_run_of_steps_in_contact():
    log = _ContactLog()
    touch = [None, (1e-4, "r1", "t1"), (3e-4, "r2", "t2"), (2e-4, "r1", "t1"), None,
             (5e-5, "r3", "t3"), None]
    for k, deepest in enumerate(touch):
        log.add(0.001 * (k + 1), deepest)
    assert log.count == 2
    assert log.events == [
        {"start_s": 0.002, "end_s": 0.004, "depth_mm": pytest.approx(0.3), "robot": "r2",
         "trolley": "t2"},
        {"start_s": 0.006, "end_s": 0.006, "depth_mm": pytest.approx(0.05), "robot": "r3",
         "trolley": "t3"}]
    for k in range(2 * _ContactLog.MAX_EVENTS):  # only the first ones are kept, all counted
        log.add(1.0 + 0.002 * k, (1e-4, "r", "t"))
        log.add(1.001 + 0.002 * k, None)
    assert log.count == 2 + 2 * _ContactLog.MAX_EVENTS
    assert len(log.events) == _ContactLog.MAX_EVENTS


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    output = tmp_path_factory.mktemp("results")
    code = main(["simulate", "--experiment", "both", "--output", str(output), "--no-progress",
                 "--scenario_text", TINY, "--jobs", "2"])
    return code, output


def test_outputs_exist_and_agree(tiny_run):
    code, output = tiny_run
    document = json.loads((output / "metrics.json").read_text())
    assert set(document["experiments"]) == {"stationary", "moving"}
    for name, m in document["experiments"].items():
        for suffix in ("_log.npz", "_fig5.png", "_fig8.png", "_meshcat.html"):
            assert (output / f"{name}{suffix}").stat().st_size > 0, name + suffix
        log = np.load(output / f"{name}_log.npz")
        assert log["step4"].any()
        # The tool error is the last attempt's (an earlier one was aborted and retreated).
        step4 = log["step4"] & (log["attempt"] == log["attempt"][-1])
        if step4.any():
            error = np.linalg.norm(log["p_BE"][step4] - log["p_BE_desired"][step4], axis=1) * 1e3
            assert m["ee_error_mm"]["max"] == pytest.approx(error.max(), abs=1e-3)
        else:  # the retry was aborted before step 4
            assert m["retries"] > 0 and np.isnan(m["ee_error_mm"]["max"])
        assert m["loading_ok"] == (m["ee_error_mm"]["max"] < 6.0 and not m["contact"]
                                   and not m["abort_reason"])
        assert m["outcome"] == ("contact" if m["contact"] else "aborted" if m["abort_reason"]
                                else "loaded" if m["loading_ok"] else "missed")
        assert m["contact"] == (m["contact_count"] > 0) == bool(m["contact_events"])
        assert m["frames"]["processed"] == len(log["t_frame"])
        assert len(log["t"]) == len(log["phi_true"]) == len(log["p_BE"]) == len(log["q"])
        # The program's mode (1 wait, 2 track, 3 retreat, 4 aborted) and the joints, from home.
        assert set(np.unique(log["program_mode"])) <= {1.0, 2.0, 3.0, 4.0}
        assert log["program_mode"][0] == 1.0 and 2.0 in log["program_mode"]
        np.testing.assert_allclose(np.degrees(log["q"][0]), [28.6, -80.1, -85.5, -14.4, 101.2,
                                                             0.0], atol=0.05)
        # theta at the end; after the cut-off (cutoff_s of TINY) theta1, theta2 stay as the
        # filter froze them and theta3 goes on learning (estimator.dynamics_learning_s).
        after = log["theta_hat"][log["t_frame"] > 2.0]
        np.testing.assert_allclose(m["theta_hat"], after[-1], atol=1e-6)
        np.testing.assert_array_equal(after[:, :2], np.tile(after[0, :2], (len(after), 1)))
        assert np.ptp(after[:, 2]) > 0
        assert m["realtime_factor"] > 0
    # The exit code says whether both experiments loaded the part.
    assert code == (0 if all(m["loading_ok"] for m in document["experiments"].values()) else 1)


def test_prediction_is_closer_than_a_hold_when_swinging(tiny_run):
    _, output = tiny_run
    m = json.loads((output / "metrics.json").read_text())["experiments"]["moving"]
    # Between frames the trolley moves; the model's prediction tracks it, a hold does not.
    assert m["prediction_rmse_deg"][1] < m["hold_rmse_deg"][1]


def test_bad_jobs_rejected(capsys):
    assert main(["simulate", "--jobs", "0", "--no-progress"]) == 2
    assert "--jobs" in capsys.readouterr().err
