"""The typed scenario: base file, overlays, and errors that name the key."""

import dataclasses

import pytest

from drake_swing.scenario import BASE_SCENARIO, Scenario, ScenarioError, load_scenario


def test_base_scenario_sets_every_field_and_validates():
    scenario = load_scenario()
    assert isinstance(scenario, Scenario)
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
    ("control: {filter_max_jerk: [400.0]}", r"control\.filter_max_jerk"),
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


def test_base_must_set_every_field(tmp_path):
    # A base file that forgets a key is an error naming it, not a silent default.
    lines = BASE_SCENARIO.read_text().splitlines()
    base = tmp_path / "base.yaml"
    base.write_text("\n".join(line for line in lines if "latency_std_s" not in line))
    with pytest.raises(ScenarioError, match="latency_std_s"):
        load_scenario(base=base)


def test_unset_placeholder_is_reported():
    from drake_swing.scenario import validate

    scenario = load_scenario()
    scenario = dataclasses.replace(
        scenario, simulation=dataclasses.replace(scenario.simulation, duration_s=float("nan")))
    with pytest.raises(ScenarioError, match=r"simulation\.duration_s is not set"):
        validate(scenario)
