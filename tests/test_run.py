"""`drake-swing run` end to end against the loopback UR emulator on 127.0.0.1.

The emulator (its own process, ur_rtde's default ports) is started once for the module and
starts at the scenario's home pose, as an operator would leave the robot. The loading station
runs at realtime rate 1 on small images (128 x 96, focal length scaled with the size) and 200
particles so that it stays near real time on a small machine.
"""

import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drake_swing.apps.cli import main
from drake_swing.apps.run import RunFailed, run_live
from drake_swing.scenario import load_scenario
from drake_swing.stations.hardware_world import make_driver_config
from drake_swing.testing.support import HOME, HOST, hard_timeout, small_cameras
from drake_swing.testing.ur_emulator import Command
from drake_swing.testing.ur_emulator_process import UrEmulatorProcess

pytestmark = pytest.mark.slow  # drives the emulator in real time

# The raster (the default renderer) renders the simulated cameras.
SMALL = small_cameras(128, 96) + "estimator: {num_particles: 200}\n"


def cli(*args: str, timeout: float = 90.0) -> subprocess.CompletedProcess:
    """`drake-swing ARGS` in a fresh interpreter, as a user runs it."""
    return subprocess.run([sys.executable, "-m", "drake_swing.apps.cli", *args],
    capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sim_run(emulator: UrEmulatorProcess, tmp_path_factory) -> dict:
    """`drake-swing run --camera sim --duration 2 --record` and what the emulator saw."""
    output = tmp_path_factory.mktemp("run")
    before = emulator.call("command_counts")
    programs = len(emulator.call("programs_received"))
    start = time.monotonic()
    result = cli("run", "--robot-ip", HOST, "--camera", "sim", "--duration", "2",
                 "--scenario_text", SMALL, "--output", str(output), "--record")
    return {"result": result, "wall": time.monotonic() - start, "output": output,
            "before": before, "after": emulator.call("command_counts"),
            "programs": emulator.call("programs_received")[programs:],
            "running": emulator.call("program_running"), "q": emulator.q}


def test_cli_run_with_simulated_cameras_drives_the_emulator(sim_run) -> None:
    result = sim_run["result"]
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((sim_run["output"] / "run_summary.json").read_text())
    timing = summary["driver_timing"]
    print(f"\n`drake-swing run --camera sim --duration 2`: exit 0 in {sim_run['wall']:.1f} s "
          f"(process); realtime factor {summary['realtime_factor']:.2f}; {summary['commands_sent']}"
          f" commands, update interval {timing['interval_mean_ms']:.2f} +- "
          f"{timing['interval_std_ms']:.2f} ms, max {timing['interval_max_ms']:.1f} ms, "
          f"{timing['late_cycles']} late, controller stall max "
          f"{timing['controller_stall_max_ms']:.0f} ms; {summary['frames_delivered']} frames, "
          f"{summary['estimates']} estimates, {summary['estimates_skipped']} skipped")
    assert "connected to UR controller 3.15.7.106331 (UR5) at 127.0.0.1" in result.stdout
    assert "done: 2.00 s" in result.stdout
    assert not summary["stopped"], summary["stop_cause"]
    assert summary["sim_time_s"] == pytest.approx(2.0)
    assert summary["commands_sent"] == 250  # every 8 ms of simulated time
    # The rig's own process delivers at 35 Hz when it has a core; on a busy machine fewer.
    assert summary["frames_delivered"] >= 20
    # Each frame is estimated or skipped (the estimator, when free, takes the newest), but for
    # those after the last it took; how many it skips depends on the cores it gets (33 of 74
    # estimated once in `.ci/run`, session 20, with both cores taken by other tests).
    assert summary["estimates"] + summary["estimates_skipped"] <= summary["frames_delivered"]
    assert summary["estimates"] >= 10
    # The cameras came from the rig's own process, which said what it sent when it stopped.
    assert "camera rig" in summary["scheduling"]
    assert summary["camera_rig"]["frames_sent"] >= summary["frames_delivered"]
    # What reached the controller: one control script, servoing, then a clean stop.
    before, after = sim_run["before"], sim_run["after"]
    assert sim_run["programs"] == ["rtde_control"]
    assert after[Command.SERVOJ] - before.get(Command.SERVOJ, 0) >= 200
    assert after[Command.SERVO_STOP] - before.get(Command.SERVO_STOP, 0) == 1
    assert after[Command.STOP_SCRIPT] - before.get(Command.STOP_SCRIPT, 0) == 1
    assert not sim_run["running"]
    np.testing.assert_allclose(sim_run["q"], HOME, atol=1e-3)  # the program holds home to 10 s


def test_recorded_run_replays_through_run(sim_run, emu, tmp_path) -> None:
    recording = sim_run["output"] / "recording"
    manifest = json.loads((recording / "manifest.json").read_text())
    assert len(manifest["frames"]) >= 20
    scenario = load_scenario(None, SMALL)
    lines: list[str] = []
    policy = os.sched_getscheduler(0)
    with hard_timeout(30.0):
        summary = run_live(scenario, HOST, f"replay:{recording}", 1.5, tmp_path, log=lines.append)
    assert os.sched_getscheduler(0) == policy  # real-time priority only during the run
    recorded = sum(f["t_delivered"] <= 1.5 for f in manifest["frames"])
    print(f"\nreplay run: realtime factor {summary.realtime_factor:.2f}, update interval "
          f"{summary.driver_timing['interval_mean_ms']:.2f} +- "
          f"{summary.driver_timing['interval_std_ms']:.2f} ms, max "
          f"{summary.driver_timing['interval_max_ms']:.1f} ms")
    assert not summary.stopped
    assert abs(summary.frames_delivered - recorded) <= 1
    assert summary.estimates >= recorded - 2
    assert summary.commands_sent == 188  # updates at 0, 8, ..., 1496 ms
    assert lines[-1].startswith("done: 1.50 s")


def test_estimates_that_stop_coming_stop_the_run(sim_run, emu, tmp_path) -> None:
    # The recording ends by 2 s; the estimate then ages past stale_after_s (0.25 s). The
    # watchdog is armed from 1 s; the spread limit is wide for the 128 x 96 images.
    recording = sim_run["output"] / "recording"
    scenario = load_scenario(None, SMALL)
    config = make_driver_config(scenario, estimate_grace_s=1.0,
                                          max_angle_std_rad=math.radians(30.0))
    stops = emu.call("command_counts").get(Command.SERVO_STOP, 0)
    with hard_timeout(30.0), pytest.raises(RunFailed, match="stale estimate") as failure:
        run_live(scenario, HOST, f"replay:{recording}", 4.0, tmp_path, driver_config=config,
            log=lambda line: None)
    summary = json.loads((tmp_path / "run_summary.json").read_text())
    print(f"\n{failure.value}")
    assert summary["stopped"] and summary["stop_kind"] == "watchdog"
    # Stopped once the newest estimate is 0.25 s old, at 1 s (armed) at the earliest and at
    # the latest 0.35 s after the recording's last frame is. How early depends on whether
    # the filter kept up with the replay (on a busy core it falls behind, and its estimate is
    # stale sooner): the stop names an estimate of a recorded frame, really that old.
    last = max(f["t_acquired"] for f in json.loads(
        (recording / "manifest.json").read_text())["frames"])
    assert 1.0 - 0.01 < summary["sim_time_s"] < max(last + 0.25, 1.0) + 0.35
    named = re.search(r"t_hat = ([0-9.]+) s\) is ([0-9.]+) s old", str(failure.value))
    assert named is not None, failure.value
    # The age is printed to the millisecond: an age just past 0.25 s prints as 0.250.
    assert float(named.group(1)) <= last + 1e-3 and float(named.group(2)) >= 0.25
    assert emu.call("command_counts")[Command.SERVO_STOP] >= stops + 1
    assert not emu.call("program_running")


def test_cli_run_against_no_robot_fails_quickly_naming_it(emu) -> None:
    emu.drop_connections(keep_listening=False)
    result = cli("run", "--robot-ip", HOST, "--camera", "sim", "--duration", "1",
                 "--scenario_text", SMALL)
    assert result.returncode == 1
    assert "drake-swing run:" in result.stderr
    assert "127.0.0.1:30004 is unreachable" in result.stderr


def test_cli_run_rejects_a_bad_camera_spec(capsys) -> None:
    assert main(["run", "--robot-ip", HOST, "--camera", "usb:0", "--duration", "1"]) == 1
    assert ("camera spec 'usb:0': expected sim, sim:PRIORITY, replay:DIR or opencv:SPEC"
            in capsys.readouterr().err)


def test_cli_run_rejects_a_bad_duration(capsys) -> None:
    assert main(["run", "--robot-ip", HOST, "--camera", "sim", "--duration", "0"]) == 2
    assert "--duration" in capsys.readouterr().err


def test_missing_recording_is_a_clear_failure(tmp_path: Path) -> None:
    with pytest.raises(RunFailed, match="has no manifest.json"):
        run_live(load_scenario(None, SMALL), HOST, f"replay:{tmp_path}", 1.0)


def test_an_error_while_closing_does_not_hide_the_cause(emu, tmp_path, monkeypatch) -> None:
    from drake_swing.hardware.cameras import FrameRecorder, RecordingError

    def broken_close(self):
        raise RecordingError("writing the recording: disk full")

    monkeypatch.setattr(FrameRecorder, "close", broken_close)
    emu.drop_connections(keep_listening=False)
    with pytest.raises(RunFailed) as failure:
        run_live(load_scenario(None, SMALL), HOST, "sim", 1.0, tmp_path, record=True,
                 log=lambda line: None)
    message = str(failure.value)
    assert "127.0.0.1:30004 is unreachable" in message  # the cause, first
    assert "(while closing: writing the recording: disk full)" in message
    summary = json.loads((tmp_path / "run_summary.json").read_text())
    assert summary["stopped"] and "unreachable" in summary["stop_cause"]


def test_an_earlier_recording_is_not_mixed_with_a_new_one(tmp_path) -> None:
    (tmp_path / "recording").mkdir()
    (tmp_path / "recording" / "manifest.json").write_text("{}")
    with pytest.raises(RunFailed, match="recording already holds a recording: give another"):
        run_live(load_scenario(None, SMALL), HOST, "sim", 1.0, tmp_path, record=True)
