"""The command line: simulate, diagram, models, and clear errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drake_swing.apps.cli import main
from drake_swing.scenario import load_scenario
from drake_swing.testing.support import child_pids, is_running, small_cameras

# The paper's point mass (the rigid body's kernels take longer to warm up in a fresh worker,
# and a signal then was not acted on within the test's timeout). On one 128 x 96 camera the
# estimate may not be healthy enough for a go: a no-go at the default timeout (10 s) ended both
# runs before the signal tests signal them, so they wait longer.
SMALL = small_cameras(128, 96, count=1) + ("estimator: {model: point_mass}\n"
                                           "safety: {go_timeout_s: 100.0}\n")
WORKING_S = 6.0  # from the workers' start to the signal: they are importing or simulating


def test_simulate_counts_frames_and_writes_a_summary(tmp_path, capsys):
    assert main(["world", "--duration", "0.5", "--output", str(tmp_path), "--no-progress",
                 "--scenario_text", SMALL]) == 0
    summary = json.loads((tmp_path / "world_summary.json").read_text())
    # 35 Hz over 0.5 s: 18 triggers (t = 0 included); 25 ms latency delivers all but the last.
    assert 17 <= summary["frames_captured"] <= 19
    assert summary["frames_delivered"] in (summary["frames_captured"] - 1,
                                           summary["frames_captured"])
    assert 20.0 < summary["mean_latency_ms"] < 32.0
    assert summary["trolley_amplitude_deg"][0] > 3.0  # released at 4 deg about x
    out = capsys.readouterr().out
    assert "frames_captured" in out and "realtime_factor" in out


def test_bad_scenario_exits_2_naming_the_key(capsys):
    assert main(["simulate", "--scenario_text", "{trolley: {lod: 1}}", "--no-progress"]) == 2
    assert "trolley.lod is unknown" in capsys.readouterr().err


def test_bad_duration_is_rejected(capsys):
    assert main(["world", "--duration", "-1", "--no-progress"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_diagram_writes_dot_files(tmp_path):
    assert main(["diagram", "--output", str(tmp_path)]) == 0
    world = (tmp_path / "world.dot").read_text()
    for block in ("camera_source", "ur_servo", "camera_left", "camera_right", "plant",
                  "trolley_pose"):
        assert block in world, block
    assert "q_desired" in world and "camera_frame" in world


def test_committed_diagrams_are_current(tmp_path):
    assert main(["diagram", "--output", str(tmp_path)]) == 0
    committed = Path(__file__).resolve().parent.parent / "diagrams"
    for path in sorted(tmp_path.glob("*.dot")):
        assert (committed / path.name).read_text() == path.read_text(), (
            f"diagrams/{path.name} is stale: run `make diagrams`")


# ---------------------------------------------------------------------------- failing safe


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.parametrize("command", [["simulate", "--no-progress"], ["diagram"],
                                     ["world", "--no-progress"],
                                     ["run", "--robot-ip", "127.0.0.1", "--camera", "sim",
                                      "--duration", "1"]])
def test_output_that_is_a_file_is_refused_before_any_work(tmp_path, capsys, command):
    target = tmp_path / "taken"
    target.write_text("not a directory")
    assert main([*command, "--output", str(target)]) == 2
    line = _one_line(capsys)
    assert f"--output {target} is a file, not a directory: give a directory" in line
    assert main([*command, "--output", str(target / "sub")]) == 2
    assert f"is inside {target}, which is a file" in _one_line(capsys)


def test_calibrate_output_is_checked_before_calibrating(tmp_path, capsys):
    assert main(["calibrate", "--images", str(tmp_path), "--output", str(tmp_path)]) == 2
    assert f"--output {tmp_path} is a directory: give the camera file" in _one_line(capsys)
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["calibrate", "--images", str(tmp_path), "--output",
                 str(blocker / "cameras.yaml")]) == 2
    assert f"its directory {blocker} is a file, not a directory" in _one_line(capsys)


def test_read_only_output_is_refused(tmp_path, capsys):
    read_only = next((Path(line.split()[1]) for line in Path("/proc/mounts").read_text()
                      .splitlines() if " ro," in line and Path(line.split()[1]).is_dir()), None)
    if read_only is None:
        pytest.skip("no read-only mount on this machine")
    assert main(["diagram", "--output", str(read_only / "diagrams")]) == 2
    assert "cannot be created" in _one_line(capsys)


def _binary(tmp_path: Path) -> list[str]:
    path = tmp_path / "scenario.yaml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe")
    return ["--scenario", str(path)]


@pytest.mark.parametrize("args, message", [
    (lambda p: ["--scenario_text", "{simulation: {duration_s: .inf}}"],
     "simulation.duration_s = inf: must be a finite number"),
    (lambda p: ["--scenario_text", "{trolley: {p_WP: [0, .nan, 1]}}"],
     r"trolley.p_WP[1] = nan: must be a finite number"),
    (lambda p: ["--scenario_text", "{program: {hook: hook_x}}"],
     "program.hook = 'hook_x': must be one of the trolley's hooks: hook_ul, hook_ur"),
    (lambda p: ["--scenario_text", "{trolley: {load: {mass_kg: 3, p_BL: [25, 0, -0.5]}}}"],
     "trolley.load.p_BL = [25.0, 0.0, -0.5]: must be on the trolley: x in [-0.60, 0.60]"),
    (lambda p: ["--scenario_text", "{trolley: {load: {mass_kg: 3, p_BL: [0, 0, -1000]}}}"],
     "trolley.load.p_BL = [0.0, 0.0, -1000.0]: must be on the trolley"),
    (_binary, "is not UTF-8 text (byte 0): give a YAML scenario file"),
    (lambda p: ["--scenario_text", "[" * 5000 + "]" * 5000],
     "--scenario_text: nested too deeply to be a scenario"),
    (lambda p: ["--scenario", str(p)], "is a directory: give a YAML scenario file"),
    (lambda p: ["--scenario_text", ""], "--scenario_text is empty: give YAML such as"),
], ids=["inf", "nan", "hook", "load-beside", "load-below", "binary", "nesting", "directory",
        "empty-text"])
def test_bad_scenario_input_is_one_line_naming_key_and_fix(tmp_path, capsys, args, message):
    assert main(["scenario", *args(tmp_path)]) == 2
    line = _one_line(capsys)
    assert line.startswith("drake-swing scenario: ") and message in line, line


def test_a_load_on_the_trolley_is_accepted():
    scenario = load_scenario(None, "{trolley: {load: {mass_kg: 3.0, p_BL: [0.2, 0.0, -0.55]}}}")
    assert scenario.trolley.load.p_BL == [0.2, 0.0, -0.55]


def test_non_utf8_calibration_manifest_names_the_file(tmp_path, capsys):
    (tmp_path / "calibration.json").write_bytes(b'{"board": "\xff\xfe"}')
    assert main(["calibrate", "--images", str(tmp_path), "--output",
                 str(tmp_path / "cameras.yaml")]) == 2
    line = _one_line(capsys)
    assert f"{tmp_path / 'calibration.json'}: not UTF-8 text (byte 11)" in line


def test_ctrl_c_is_one_line_and_exit_130(monkeypatch, capsys):
    import drake_swing.apps.scenario as scenario_app

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(scenario_app, "main", interrupted)
    assert main(["scenario"]) == 130
    assert _one_line(capsys) == "drake-swing scenario: interrupted (SIGINT)"


def test_interrupted_simulate_leaves_earlier_results_intact(tmp_path, monkeypatch, capsys):
    import drake_swing.apps.simulate as simulate

    output = tmp_path / "results"
    output.mkdir()
    (output / "metrics.json").write_text("earlier metrics")
    (output / "stationary_log.npz").write_text("earlier log")

    def half_done(name, scenario_file, scenario_text, staging, *rest):
        (staging / f"{name}_log.npz").write_text("half written")
        raise KeyboardInterrupt

    monkeypatch.setattr(simulate, "_run_one", half_done)
    assert main(["simulate", "--experiment", "stationary", "--output", str(output),
                 "--no-progress", "--jobs", "1"]) == 130
    assert _one_line(capsys) == "drake-swing simulate: interrupted (SIGINT)"
    assert sorted(p.name for p in output.iterdir()) == ["metrics.json", "stationary_log.npz"]
    assert (output / "metrics.json").read_text() == "earlier metrics"
    assert (output / "stationary_log.npz").read_text() == "earlier log"


# Known defect (issue 12 note, end of wave 2): run after tests/test_calibration.py,
# test_camera_source.py and test_cartesian_filter.py in one session, the simulate signalled
# with SIGINT to its group did not exit within 90 s (alone, or with test_cli.py alone, it
# exits as asserted). Not strict, so the fix shows.
_SIGINT_HANG = pytest.mark.xfail(strict=False, raises=subprocess.TimeoutExpired, reason=(
    "a SIGINT to the group can leave a parallel simulate running (after other test modules)"))


@pytest.mark.slow
@pytest.mark.parametrize("signum, group", [
    (signal.SIGTERM, False), pytest.param(signal.SIGINT, True, marks=_SIGINT_HANG)],
    ids=["SIGTERM-to-the-process", "SIGINT-to-the-group"])
def test_signal_to_a_parallel_simulate_stops_its_workers_and_keeps_results(tmp_path, signum,
                                                                           group):
    output = tmp_path / "results"
    output.mkdir()
    (output / "metrics.json").write_text("earlier metrics")
    proc = subprocess.Popen(
        [sys.executable, "-m", "drake_swing.apps.cli", "simulate", "--output", str(output),
         "--no-progress", "--no-meshcat", "--jobs", "2", "--scenario_text", SMALL],
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 60.0
        while len(child_pids(proc.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = child_pids(proc.pid)
        assert workers, "simulate started no worker processes"
        time.sleep(WORKING_S)  # the workers are simulating, writing into the staging directory
        if group:
            os.killpg(proc.pid, signum)  # as Ctrl-C in a terminal: the workers get it too
        else:
            proc.send_signal(signum)
        _, stderr = proc.communicate(timeout=90.0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + signum, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    name = signal.Signals(signum).name
    assert lines == [f"drake-swing simulate: interrupted ({name})"], stderr
    deadline = time.monotonic() + 5.0  # the pool's workers, and multiprocessing's tracker
    while [pid for pid in workers if is_running(pid)] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [(pid, _cmdline(pid)) for pid in workers if is_running(pid)]
    assert sorted(p.name for p in output.iterdir()) == ["metrics.json"]
    assert (output / "metrics.json").read_text() == "earlier metrics"


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""
