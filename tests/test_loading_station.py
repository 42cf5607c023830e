"""The closed loop of Figure 3 around the simulated world: a few seconds on small images."""

import numpy as np
import pytest

from drake_swing.apps.simulate import EXPERIMENTS
from drake_swing.scenario import ScenarioError, load_scenario
from drake_swing.stations.loading_station import simulated_station
from drake_swing.stations.simulated_world import build_world
from drake_swing.stations.ur5 import TOOL_FRAME, make_control_plant, tool_pose
from drake_swing.testing.support import small_cameras

pytestmark = pytest.mark.slow  # runs the closed loop

# Tracking starts after the estimator's 2.5 s acquisition and 2.5 s of ascent. The paper's
# point mass: on 256 x 192 images the rigid body's posterior spread crosses the 0.5 deg limit
# 1.5 s after the go (with 500 or 1000 particles; not at 1024 x 768, README "Sweep") and the
# program aborts, which is not what this test is about.
START_S = 5.0
SMALL = small_cameras(256, 192) + f"""
estimator: {{model: point_mass, cutoff_s: {START_S}, num_particles: 500}}
program: {{start_s: {START_S}, t_approach_s: 3.0, t_move_s: 3.0, t_hold_s: 1.0}}
"""


@pytest.fixture(scope="module")
def swinging_run():
    scenario = load_scenario(EXPERIMENTS["moving"], SMALL)
    world, station, simulator = simulated_station(scenario)
    context = simulator.get_mutable_context()
    wc = station.world.GetMyContextFromRoot(context)
    tc = station.trajectory.GetMyContextFromRoot(context)
    plant_context = world.plant.GetMyContextFromRoot(context)
    tool = world.plant.GetFrameByName(TOOL_FRAME)
    program = station.program
    rows = []
    for t in np.arange(0.008, START_S + 5.0, 0.008):
        simulator.AdvanceTo(t)
        X_WB = station.world.GetOutputPort("X_WB").Eval(wc)
        p_BE = X_WB.inverse() @ tool.CalcPoseInWorld(plant_context).translation()
        start = station.trajectory.X_BE_start(tc)
        reference = (program.program.X_BE(t - program.start_s, start, program.T1, program.T2)
                     .translation() if start is not None else p_BE)
        rows.append(np.r_[t, p_BE, reference, station.world.GetOutputPort("trolley_state")
                          .Eval(wc)[:3]])
    limited = station.limiter.GetOutputPort("limited").Eval(
        station.limiter.GetMyContextFromRoot(context))[0]
    return np.array(rows), limited


def test_tool_follows_the_swinging_trolley(swinging_run):
    rows, _ = swinging_run
    t = rows[:, 0]
    # the end of the approach and the start of step 4
    tracking = (t > START_S + 2.0) & (t < START_S + 4.5)
    error = np.linalg.norm(rows[tracking, 1:4] - rows[tracking, 4:7], axis=1) * 1e3
    swing = np.degrees(np.ptp(rows[tracking, 8]))
    print(f"tool error in B: rms {np.sqrt(np.mean(error**2)):.2f} mm, max {error.max():.2f} mm; "
          f"trolley swing {swing:.2f} deg peak to peak")
    assert swing > 3.0, "the trolley must be swinging for this test to mean anything"
    # A tool standing still would be off by centimetres in B: 8 deg at the hook is ~7 cm.
    assert error.max() < 6.0  # the paper's loading tolerance, on 256 x 192 images


def test_the_joint_limiter_passes_a_normal_run_unchanged(swinging_run):
    _, limited = swinging_run
    assert limited == 0  # every IK command of the run was one the UR5 accepts


def test_home_is_out_of_the_trolleys_reach_so_a_retreat_can_go_round_it():
    """With the defaults, the way home round the trolley ends where the tube keeps the margin
    (trajectory_source): else no retreat could take it."""
    from drake_swing.math.trolley import TrolleyReach, load_geometry

    scenario = load_scenario()
    safety = scenario.safety
    X_WE_home = tool_pose(make_control_plant(scenario), np.radians(scenario.robot.home_q_deg))
    reach = TrolleyReach.of(load_geometry().bar_points_B(), np.radians(safety.reach_tilt_deg))
    p_WP = np.array(scenario.trolley.p_WP)
    clearance = reach.distance(np.array([X_WE_home.translation() - d * X_WE_home.rotation().col(2)
                                         - p_WP for d in (0.0, 0.15)])).min()
    assert clearance == pytest.approx(0.115, abs=0.001)  # README "Safety"
    assert clearance > safety.reach_margin_m


def test_control_plant_matches_the_world_robot():
    scenario = load_scenario()
    world = build_world(scenario)
    q = np.radians(scenario.robot.home_q_deg)
    context = world.plant.CreateDefaultContext()
    world.plant.SetPositions(context, world.robot, q)
    X_world = world.plant.GetFrameByName(TOOL_FRAME).CalcPoseInWorld(context)
    X_control = tool_pose(make_control_plant(scenario), q)
    np.testing.assert_allclose(X_control.GetAsMatrix4(), X_world.GetAsMatrix4(), atol=1e-12)


def test_estimator_cameras_come_from_the_calibration_file(tmp_path):
    import yaml

    from drake_swing.scenario import ScenarioError
    from drake_swing.stations.cameras import camera_model, estimator_cameras

    scenario = load_scenario()
    ideal = {c.name: camera_model(c) for c in scenario.cameras}
    assert estimator_cameras(scenario, ideal) == [ideal[c.name] for c in scenario.cameras]
    entries = []
    for c in scenario.cameras:
        R_WC, p_WC = ideal[c.name].X_WC
        entries.append({"name": c.name, "width": c.width, "height": c.height,
                        "focal_px": [1105.0, 1104.0], "principal_point_px": [512.0, 384.0],
                        "distortion": [0.0] * 5, "p_WC": p_WC.tolist(),
                        "R_WC": R_WC.tolist()})
    path = tmp_path / "cameras.yaml"
    path.write_text(yaml.safe_dump({"cameras": entries}))
    scenario.estimator.camera_file = str(path)
    cameras = estimator_cameras(scenario, ideal)
    np.testing.assert_allclose(cameras[0].K[0, 0], 1105.0)
    np.testing.assert_allclose(cameras[1].R_CW, ideal["camera_right"].R_CW, atol=1e-12)
    path.write_text("cameras: [{name: camera_left}]\n")
    with pytest.raises(ScenarioError, match="estimator.camera_file"):
        estimator_cameras(scenario, ideal)


def test_camera_errors_move_the_estimator_cameras_only():
    from drake_swing.stations.cameras import camera_model, estimator_cameras

    scenario = load_scenario(None, "{estimator: {camera_errors: [{camera: camera_right, "
                                   "p_error_m: [0.001, 0, 0], rpy_error_deg: [0, 0, 0.05]}]}}")
    ideal = {c.name: camera_model(c) for c in scenario.cameras}
    left, right = estimator_cameras(scenario, ideal)
    assert left == ideal["camera_left"]
    R_true, p_true = ideal["camera_right"].X_WC
    R_model, p_model = right.X_WC
    np.testing.assert_allclose(p_model - p_true, [0.001, 0.0, 0.0], atol=1e-12)
    angle = np.degrees(np.arccos(np.clip((np.trace(R_true.T @ R_model) - 1) / 2, -1, 1)))
    assert abs(angle - 0.05) < 1e-6
    # about the optical axis (camera z): the axis itself does not move
    np.testing.assert_allclose(R_model[:, 2], R_true[:, 2], atol=1e-12)


def test_camera_errors_must_name_a_scenario_camera():
    with pytest.raises(ScenarioError, match="camera_errors"):
        load_scenario(None, "{estimator: {camera_errors: [{camera: nope}]}}")
