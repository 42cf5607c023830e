"""The typed scenario: defaults that run, overlays, and errors that name the key."""

import dataclasses

import pytest

from drake_swing.apps.cli import main
from drake_swing.scenario import Scenario, ScenarioError, dump_scenario, load_scenario, validate


def test_the_defaults_are_the_paper_station_and_validate():
    validate(Scenario())
    scenario = load_scenario()
    assert scenario == Scenario()
    assert scenario.camera_timing.rate_hz == 35.0
    assert [c.width for c in scenario.cameras] == [1024, 1024]
    assert scenario.trolley.load is None


def test_issue_example_overlay():
    text = """
random_seed: 0
trolley:
  load: {mass_kg: 3.0, p_BL: [0.20, 0.0, -0.55]}
  initial_angles_deg: [4.0, -3.0, 0.0]
  initial_rates_deg_s: [0.0, 0.0, 0.0]
"""
    scenario = load_scenario(scenario_text=text)
    assert scenario.trolley.load.mass_kg == 3.0
    assert scenario.trolley.load.p_BL == [0.20, 0.0, -0.55]
    # Keys the overlay does not mention keep the base value.
    assert scenario.trolley.p_WP == load_scenario().trolley.p_WP


def test_file_then_text_overlay_order(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("random_seed: 5\ncamera_timing: {rate_hz: 30.0}\n")
    scenario = load_scenario(path, "random_seed: 7")
    assert scenario.random_seed == 7
    assert scenario.camera_timing.rate_hz == 30.0


def test_load_null_removes_a_load():
    scenario = load_scenario(scenario_text="trolley: {load: {mass_kg: 1.0, p_BL: [0, 0, -0.5]}}")
    assert scenario.trolley.load is not None
    path_text = "trolley: {load: null}"
    assert load_scenario(scenario_text=path_text).trolley.load is None


@pytest.mark.parametrize("text, message", [
    ("trolley: {lod: 1}", r"trolley\.lod is unknown; trolley takes: p_WP"),
    ("cameras: [{nme: a}]", r"cameras\[0\]\.nme is unknown"),
    ("trolley: {load: {mass_kg: abc}}", r"trolley\.load\.mass_kg must be a number"),
    ("random_seed: 1.5", r"random_seed must be an integer"),
    ("cameras: [{name: a, width: 1.5}]", r"cameras\[0\]\.width must be an integer"),
    ("trolley: [1]", r"trolley must be a mapping"),
    ("trolley: {p_WP: 3}", r"trolley\.p_WP must be a list"),
    ("camera_timing: {rate_hz: -1}", r"camera_timing\.rate_hz = -1\.0: must be in \(0, 500\]"),
    ("trolley: {load: {mass_kg: -2, p_BL: [0, 0, -0.5]}}", r"trolley\.load\.mass_kg"),
    ("trolley: {load: {mass_kg: 2, p_BL: [0, 0, 0.5]}}", r"below the pivot"),
    ("trolley: {load: {mass_kg: 2}}", r"trolley\.load\.p_BL = \[\]: must be a list of 3"),
    ("trolley: {initial_angles_deg: [95, 0, 0]}", r"trolley\.initial_angles_deg"),
    ("robot: {home_q_deg: [0, 0, 0]}", r"robot\.home_q_deg"),
    ("robot: {servo: {delay_s: 0.005}}", r"robot\.servo\.delay_s .* whole number of periods"),
    ("camera_timing: {drop_probability: 1.0}", r"camera_timing\.drop_probability"),
    ("camera_timing: {jitter_std_s: 0.02}", r"camera_timing\.jitter_std_s"),
    ("cameras: []", r"cameras .* at least one camera"),
    ("simulation: {time_step_s: 0.01}", r"simulation\.time_step_s"),
    (": :", r"--scenario_text: not valid YAML"),
    ("estimator: {gain_decay: 2.0}", r"estimator\.gain_decay"),
    ("estimator: {score: fast}", r"estimator\.score"),
    ("estimator: {theta_initial: [0.0, 0.0, 2.0]}", r"estimator\.theta_initial"),
    ("estimator: {theta_average_s: -1.0}", r"estimator\.theta_average_s = -1\.0: must be >= 0"),
    ("estimator: {dynamics_learning_s: -1.0}",
     r"estimator\.dynamics_learning_s = -1\.0: must be >= 0"),
    ("safety: {exit_speed_factor: 0}", r"safety\.exit_speed_factor"),
    ("control: {cartesian_filter: {max_jerk: [400.0]}}", r"control\.cartesian_filter\.max_jerk"),
    ("program: {hook: \"\"}", r"program\.hook"),
])
def test_bad_values_name_the_key(text, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(scenario_text=text)


def test_duplicate_camera_names_rejected():
    cameras = load_scenario().cameras
    text = "cameras: [{name: a}, {name: a}]"
    with pytest.raises(ScenarioError, match=r"cameras\[\]\.name"):
        load_scenario(scenario_text=text)
    assert len(cameras) == 2


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(tmp_path / "missing.yaml")


def test_dump_reads_back_to_the_same_scenario(tmp_path, capsys):
    text = "{trolley: {load: {mass_kg: 3.0, p_BL: [0.2, 0.0, -0.55]}}, random_seed: 4}"
    scenario = load_scenario(scenario_text=text)
    path = tmp_path / "full.yaml"
    path.write_text(dump_scenario(scenario))
    assert load_scenario(path) == scenario
    # `drake-swing scenario` prints the same text.
    assert main(["scenario", "--scenario_text", text]) == 0
    assert capsys.readouterr().out == dump_scenario(scenario)


def test_block_configs_are_checked_under_their_scenario_key():
    with pytest.raises(ScenarioError, match=r"estimator\.observation\.blur_px = 4"):
        load_scenario(scenario_text="estimator: {observation: {blur_px: 4}}")
    with pytest.raises(ScenarioError, match=r"control\.cartesian_filter\.position_gain"):
        load_scenario(scenario_text="control: {cartesian_filter: {position_gain: 0.0}}")
    with pytest.raises(ScenarioError, match=r"estimator\.observation\.parallel must be true"):
        load_scenario(scenario_text="estimator: {observation: {parallel: 3}}")


def test_nan_is_out_of_range():
    scenario = load_scenario()
    scenario = dataclasses.replace(
        scenario, simulation=dataclasses.replace(scenario.simulation, duration_s=float("nan")))
    with pytest.raises(ScenarioError, match=r"simulation\.duration_s = nan"):
        validate(scenario)
