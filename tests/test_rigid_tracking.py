"""The rigid-body estimator on rendered images of randomized twisted two-axis swings with loads.

Each case is a world (robot at home) whose trolley carries a random steel load on a random bar
point and starts in a random two-axis swing of 4-10 deg about its rest tilt (which the load
sets, up to ~20 deg), with a yaw twist and rates, as the envelope sweep samples them
(drake_swing/scenarios/sweeps/envelope.yaml); the estimator
(estimator.model: rigid_body) runs on the rendered frames of two small cameras. The point mass
runs on the same frames for comparison (it cannot predict the turning).
"""

from dataclasses import replace

import numpy as np
import pytest
import yaml
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from drake_swing.math.trolley import load_geometry, load_mass_properties
from drake_swing.scenario import load_scenario
from drake_swing.stations.simulated_world import build_world
from drake_swing.systems.camera_source import CameraFrame
from drake_swing.systems.estimator import EstimatorSetup, EstimatorState, estimator_step
from drake_swing.testing.support import small_cameras

pytestmark = pytest.mark.slow  # renders and filters ~4 s of frames per case

DURATION_S, AFTER_S = 4.0, 2.0


def _case(seed: int) -> str:
    """A random load on a bar point and a random twisted two-axis swing, as scenario YAML."""
    rng = np.random.default_rng([seed, 11])
    geometry = load_geometry()
    bars = [b for b in geometry.bars if not b.hook]
    bar = bars[rng.integers(len(bars))]
    p_BL = bar.p_B + rng.uniform(0.0, 1.0) * (bar.q_B - bar.p_B)
    mass = float(rng.uniform(0.5, 4.0))
    rest = np.degrees(geometry.mass_properties().combined(
        load_mass_properties(mass, p_BL, geometry.density)).equilibrium_angles())
    direction = rng.uniform(0.0, 2.0 * np.pi)
    swing = rng.uniform(4.0, 10.0) * np.array([np.cos(direction), np.sin(direction)])
    angles = np.r_[rest + swing, rng.uniform(-10.0, 10.0)]
    rates = rng.uniform(-8.0, 8.0, 3)
    return yaml.safe_dump({
        "random_seed": seed,
        "trolley": {"load": {"mass_kg": mass, "p_BL": p_BL.tolist()},
                    "initial_angles_deg": angles.tolist(),
                    "initial_rates_deg_s": rates.tolist()}}, default_flow_style=True)


def _frames_and_truth(scenario_text: str, tmp_path, renderer: str | None = None
                      ) -> tuple[object, object, list, object]:
    """The frames and true trolley state of the scenario (rendered by `renderer`, None: the
    scenario's default)."""
    cameras = tmp_path / "cameras.yaml"
    overlay = f"simulation: {{renderer: {renderer}}}\n" if renderer else ""
    cameras.write_text(small_cameras(256, 192) + overlay)
    scenario = load_scenario([cameras], scenario_text)
    world = build_world(scenario)
    builder = DiagramBuilder()
    builder.AddNamedSystem("world", world.diagram)
    hold = builder.AddSystem(ConstantVectorSource(np.radians(scenario.robot.home_q_deg)))
    builder.Connect(hold.get_output_port(), world.diagram.GetInputPort("q_desired"))
    log = LogVectorOutput(world.diagram.GetOutputPort("trolley_state"), builder, 0.001)
    simulator = Simulator(builder.Build())
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    context = world.diagram.GetMyContextFromRoot(simulator.get_context())
    frames, last = [], -1
    for t in np.arange(0.005, DURATION_S, 0.005):
        simulator.AdvanceTo(t)
        frame: CameraFrame | None = world.diagram.GetOutputPort("camera_frame").Eval(context)
        if frame is not None and frame.seq != last:
            frames.append(frame)
            last = frame.seq
    return scenario, world, frames, log.FindLog(simulator.get_context())


def _filter(scenario, world, frames, truth_log, model: str, **config_keys
            ) -> tuple[np.ndarray, np.ndarray]:
    """Angle RMSE (deg, x y z) after AFTER_S of the estimate of `model` on the frames, and its
    last theta."""
    config = replace(scenario.estimator, model=model, **config_keys)
    setup = EstimatorSetup.create(config, world.geometry.segments_B, scenario.trolley.p_WP,
                                  [world.cameras[c.name] for c in scenario.cameras],
                                  scenario.random_seed)
    state, rows = EstimatorState(), []
    for frame in frames:
        state = estimator_step(setup, state, frame)
        rows.append(np.r_[state.t_frame, state.x_hat[:3]])
    rows = np.array(rows)
    truth = np.stack([np.interp(rows[:, 0], truth_log.sample_times(), truth_log.data()[i])
                      for i in range(3)], 1)
    after = rows[:, 0] > AFTER_S
    return np.degrees(np.sqrt(np.mean((rows[after, 1:] - truth[after]) ** 2, 0))), \
        state.filter.theta


# Six cases on the raster (the default renderer); one on VTK, the reference, so the estimator
# runs end to end on VTK's images in `make test` too.
@pytest.mark.parametrize(("seed", "renderer"), [(s, "raster") for s in range(6)] + [(0, "vtk")])
def test_rigid_body_tracks_a_twisted_two_axis_swing_with_a_load(seed, renderer, tmp_path):
    text = _case(seed)
    scenario, world, frames, truth = _frames_and_truth(text, tmp_path, renderer)
    yaw = np.degrees(truth.data()[2])
    rigid, _ = _filter(scenario, world, frames, truth, "rigid_body")
    point, _ = _filter(scenario, world, frames, truth, "point_mass")
    print(f"\ncase {seed} ({renderer}): {text.strip()}; yaw turns {yaw.min():.1f}.."
          f"{yaw.max():.1f} deg; angle RMSE after {AFTER_S} s: rigid body {rigid.round(3)} "
          f"deg, point mass {point.round(3)} deg")
    # At 256 x 192 px a pixel is ~0.3 deg of the swing: sub-pixel tracking of every axis.
    assert np.all(rigid[:2] < 0.3) and rigid[2] < 1.0


# Envelope trial 8 (seed 0): 4.3 kg at the bottom of an upright tilts the rest pose 19.4 deg
# about y; released 8 deg from it, turning at 9 deg/s.
HEAVY = ("{random_seed: 8, trolley: {load: {mass_kg: 4.269631, p_BL: [0.3, 0.0, -0.41502]}, "
         "initial_angles_deg: [2.354377, 27.612325, -2.017823], "
         "initial_rates_deg_s: [9.56013, -1.944451, 9.08402]}}")


@pytest.mark.parametrize("model", ["rigid_body", "point_mass"])
def test_the_acquisition_finds_a_heavy_loads_rest_tilt(model, tmp_path):
    """Started upright (theta_initial), both models lost this trolley within 0.4 s (README
    "The trolley model"); the acquisition (drake_swing.estimation.rest_tilt) tracks it with a
    large rate noise, then sets theta1, theta2 to the tilt it saw."""
    scenario, world, frames, truth = _frames_and_truth(HEAVY, tmp_path)
    tilt_true = np.degrees(world.mass_properties.equilibrium_angles())  # (phi_x, phi_y) at rest
    paper, _ = _filter(scenario, world, frames, truth, model, acquisition_s=0.0)
    rmse, theta = _filter(scenario, world, frames, truth, model)
    print(f"\n{model}: rest tilt {tilt_true.round(2)} deg; angle RMSE after {AFTER_S} s "
          f"{rmse.round(3)} deg, theta1, theta2 {np.degrees(theta[:2]).round(2)} deg at "
          f"{DURATION_S} s; from theta_initial {paper.round(3)} deg")
    assert np.max(paper[:2]) > 1.0  # the failure this fixes
    # (0.12 / 0.16 deg and 0.13 / 0.28 deg here: the point mass cannot predict the turning.)
    assert np.all(rmse[:2] < (0.3 if model == "rigid_body" else 0.5))
    np.testing.assert_allclose(-np.degrees(theta[:2]), tilt_true, atol=0.5)
