"""`drake-swing sweep`: space files, sampling, outcomes, and tiny sweeps locally and on Ray."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed

from drake_swing.apps.cli import main
from drake_swing.math.trolley import load_geometry
from drake_swing.resources import scenario_file
from drake_swing.scenario import load_scenario
from drake_swing.sweeps.outcomes import OUTCOMES, flatten_metrics, outcome, wilson
from drake_swing.sweeps.sampling import sample_trial
from drake_swing.sweeps.space import load_space
from drake_swing.testing.support import wait_catching

ENVELOPE = scenario_file("sweeps/envelope.yaml")
TINY = scenario_file("sweeps/tiny.yaml")
# Columns that measure the machine, not the trial.
TIMING = {"wall_time_s", "loop_wall_time_s", "realtime_factor", "estimator_ms.median",
          "estimator_ms.p99"}


def _space(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, key", [
    ("swing: {amplitude: !Uniform {min: 0, max: 1}}", "swing.amplitude is unknown"),
    ("swing: {amplitude_deg: !Uniformm {min: 0, max: 1}}", "swing.amplitude_deg"),
    ("swing: {amplitude_deg: !Uniform {min: 0}}", "swing.amplitude_deg"),
    ("swing: {amplitude_deg: !Uniform {min: 0, max: 40}}", "swing.amplitude_deg"),
    ("swing: {rates_deg_s: [0.0, 1.0]}", "swing.rates_deg_s"),
    ("load: {mass_kg: !Uniform {min: 3, max: 1}}", "load.mass_kg"),
    ("load: {hook_probability: 2.0}", "load.hook_probability"),
    ("camera_timing: {drop_probability: !Uniform {min: 0, max: 2}}",
     "camera_timing.drop_probability"),
    ("camera_timing: {latency_mean_s: !Gaussian {mean: 0.02, stddev: 0.01}}",
     "camera_timing.latency_mean_s"),
    ("camera_timing: {noise_std: fast}", "camera_timing.noise_std"),
    ("calibration: {rotation_error_deg: !UniformDiscrete {values: []}}",
     "calibration.rotation_error_deg.values"),
    ("scenarios: [no_such.yaml]", "scenarios[0]"),
    ("scenario_text: 'estimator: {num_particles: 5}'", "estimator.num_particles"),
    ("swing: [1, 2", "not valid YAML"),
    ("camera_fault: {kinds: [smoke]}", "camera_fault.kinds"),
    ("camera_fault: {cameras: [camera_middle]}", "camera_fault.cameras"),
    ("camera_fault: {duration_s: 0.0}", "camera_fault.duration_s"),
    ("camera_fault: {start_s: !Gaussian {mean: 1.0, stddev: 1.0}}", "camera_fault.start_s"),
    ("extends: no_such_space.yaml", "no_such_space.yaml"),
    ("extends: space.yaml", "extend each other"),
    ("extends: envelope.yaml\nswing: {amplitud_deg: 1.0}", "swing.amplitud_deg is unknown"),
])
def test_bad_space_file_is_one_line_naming_the_key(tmp_path, capsys, text, key):
    space = _space(tmp_path, text)
    code = main(["sweep", "--space", str(space), "--trials", "1", "--output",
                 str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert key in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()  # checked before any work


def test_output_checks_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    (out / "trials").mkdir(parents=True)
    (out / "sweep.json").write_text(json.dumps({"seed": 1, "space_values": "x"}))
    args = ["sweep", "--space", str(TINY), "--trials", "1", "--output", str(out), "--no-progress"]
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(args + ["--resume"]) == 2  # another sweep's seed and space
    err = capsys.readouterr().err
    assert "--seed" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in out.iterdir()) == ["sweep.json", "trials"]


def test_resume_refuses_trials_that_ran_another_scenario(tmp_path, capsys):
    # Same space file and seed, but trial 0 ran another scenario (as when the product's
    # defaults changed since): a resume would mix the two in one table.
    out = tmp_path / "out"
    trial = out / "trials" / "0"
    trial.mkdir(parents=True)
    (trial / "result.json").write_text(json.dumps({"trial": 0, "outcome": "loaded"}))
    (trial / "scenario.yaml").write_text("simulation: {renderer: vtk}\n")
    (out / "sweep.json").write_text(json.dumps(
        {"space": str(TINY), "space_values": yaml_dump_typed(load_space(TINY)), "seed": 0}))
    before = {p: p.read_text() for p in out.rglob("*") if p.is_file()}
    assert main(["sweep", "--space", str(TINY), "--trials", "2", "--output", str(out),
                 "--resume", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "trial 0" in err and "another scenario" in err and len(err.strip().splitlines()) == 1
    assert {p: p.read_text() for p in out.rglob("*") if p.is_file()} == before  # nothing ran


def test_simulate_scenario_needs_the_file(capsys):
    assert main(["simulate", "--experiment", "scenario", "--no-progress"]) == 2
    assert "--scenario FILE" in capsys.readouterr().err


def test_trials_depend_only_on_seed_and_index():
    space, base = load_space(ENVELOPE), load_scenario()
    a = [yaml_dump_typed(sample_trial(space, base, 5, k).scenario) for k in range(4)]
    assert a == [yaml_dump_typed(sample_trial(space, base, 5, k).scenario) for k in range(4)]
    assert yaml_dump_typed(sample_trial(space, base, 5, 3).scenario) == a[3]  # alone
    assert len(set(a)) == 4
    assert yaml_dump_typed(sample_trial(space, base, 6, 0).scenario) != a[0]
    seeds = {sample_trial(space, base, 5, k).scenario.random_seed for k in range(4)}
    assert len(seeds) == 4


FAULTS = sorted(Path(scenario_file("sweeps/faults")).glob("*.yaml"))


def test_the_latency_at_hook_sweep_draws_its_spike_in_step_4():
    """Within step 4 of the envelope's program when it goes on time: insertion, hold, unload."""
    p = load_scenario().program
    space = load_space(scenario_file("sweeps/faults/latency_at_hook.yaml"))
    f = space.camera_fault
    step4 = p.start_s + p.t_approach_s
    assert step4 <= f.start_s.min
    assert f.start_s.max + f.duration_s <= step4 + 2 * p.t_move_s + p.t_hold_s


def test_a_fault_sweep_is_the_envelope_with_its_fault_added():
    base = load_scenario()
    envelope = load_space(ENVELOPE)
    assert len(FAULTS) == 6
    for path in FAULTS:
        space = load_space(path)
        for k in range(20):
            plain = sample_trial(envelope, base, 3, k).scenario
            faulty = sample_trial(space, base, 3, k).scenario
            assert faulty.trolley == plain.trolley  # the same swing and load
            assert faulty.random_seed == plain.random_seed
            if space.camera_fault is None:
                assert faulty.camera_faults == []
                continue
            (fault,) = faulty.camera_faults
            f = space.camera_fault
            assert fault.kind in f.kinds and fault.camera in f.cameras
            lo, hi = (f.start_s.min, f.start_s.max)
            assert lo <= fault.start_s <= hi
            assert fault.duration_s == f.duration_s
            assert fault.delay_s == (f.delay_s if fault.kind == "delay" else 0.0)
    one_camera = load_space(scenario_file("sweeps/faults/one_camera_2s.yaml"))
    drawn = {(f.camera, f.kind) for k in range(40)
             for f in sample_trial(one_camera, base, 0, k).scenario.camera_faults}
    assert drawn == {(c, kind) for c in ("camera_left", "camera_right")
                     for kind in ("blackout", "freeze")}


def test_a_space_that_extends_another_replaces_only_what_it_names(tmp_path):
    (tmp_path / "base.yaml").write_text(
        "scenarios: [moving.yaml]\nswing: {amplitude_deg: 2.0, yaw_deg: 1.0}\n"
        "joint_damping_N_m_s: 0.01\n")
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "space.yaml").write_text("extends: ../base.yaml\nswing: {amplitude_deg: 5.0}\n")
    space = load_space(sub / "space.yaml")
    assert space.swing.amplitude_deg == 5.0 and space.swing.yaw_deg == 1.0
    assert space.joint_damping_N_m_s == 0.01
    # The base's scenarios stay the base's files, wherever the extending file is.
    assert [Path(p).name for p in space.scenarios] == ["moving.yaml"]
    assert Path(space.scenarios[0]).is_file()


def _distance_to_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_envelope_samples_stay_in_the_envelope():
    space, base = load_space(ENVELOPE), load_scenario()
    geometry = load_geometry()
    target = geometry.hook(base.program.hook)
    on_hook = 0
    for k in range(300):
        trial = sample_trial(space, base, 0, k)
        v, t = trial.values, trial.scenario.trolley
        assert 0.0 <= v["swing_amplitude_deg"] <= 10.0 + 1e-6
        assert abs(t.initial_angles_deg[2]) <= 10.0
        assert all(abs(r) <= 10.0 for r in t.initial_rates_deg_s)
        assert 0.0 < v["camera_timing.latency_mean_s"] <= 0.05
        assert all(0 < v[f"calibration.{c.name}.p_error_mm"] <= 1.0
                   and v[f"calibration.{c.name}.rotation_error_deg"] <= 0.05
                   for c in trial.scenario.cameras)
        if t.load is None:
            continue
        assert 0.0 < t.load.mass_kg <= 5.0
        p = np.array(t.load.p_BL)
        # On the structure (a bar's or a hook's centre line), never in the air ...
        nearest = min(geometry.bars, key=lambda b: _distance_to_segment(p, b.p_B, b.q_B))
        assert _distance_to_segment(p, nearest.p_B, nearest.q_B) < 1e-5
        assert nearest.name == v["load_on"] or nearest.hook is False
        # ... and clear of the hook the robot loads.
        assert nearest.name != target.name
        assert np.linalg.norm(p - target.p_B) >= space.load.keep_clear_m - 1e-9
        on_hook += nearest.hook
    assert 20 < on_hook < 100  # hook_probability 0.25 of ~300 loaded trials


def test_wilson_interval():
    lo, hi = wilson(5, 10)
    assert (lo, hi) == pytest.approx((0.2366, 0.7634), abs=1e-4)
    lo, hi = wilson(0, 30)
    assert lo == 0.0 and hi == pytest.approx(0.1135, abs=1e-4)
    assert wilson(30, 30)[1] == 1.0


def test_outcome_and_flattening():
    m = {"loading_ok": False, "contact": True, "theta_true": [0.0, 0.1, 0.9],
         "theta_hat": [0.01, 0.1, 0.8], "angle_rmse_deg": [1.0, 2.0, 3.0],
         "ee_error_mm": {"rms": 1.0, "max": 7.0}, "min_clearance_mm": None}
    assert outcome(m) == "contact"
    assert outcome({**m, "contact": False}) == "missed"
    assert outcome({**m, "loading_ok": True, "contact": False}) == "loaded"
    # The closed loop's own outcome decides when it gives one (an abort, a protective stop).
    assert outcome({**m, "contact": False, "outcome": "aborted"}) == "aborted"
    flat = flatten_metrics(m)
    assert flat["angle_rmse_deg.y"] == 2.0 and flat["ee_error_mm.max"] == 7.0
    assert flat["theta_error_deg.1"] == pytest.approx(np.degrees(0.01), abs=1e-4)
    assert flat["theta_error_m.3"] == pytest.approx(-0.1)


# --- tiny sweeps (each trial runs the closed loop at 128 x 96 px) ---------------------------

def _sweep(*args: str) -> list[str]:
    return ["sweep", "--no-progress", *args]


def _table(out: Path) -> list[dict]:
    with open(out / "trials.csv") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def _check_summary(out: Path, n: int) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    rows = list(csv.DictReader(open(out / "trials.csv")))
    assert summary["trials"] == n == len(rows)
    assert list(summary["outcomes"]) == list(OUTCOMES)
    assert sum(summary["outcomes"].values()) == n
    for name, count in summary["outcomes"].items():
        assert summary["outcomes"][name] == sum(r["outcome"] == name for r in rows)
        rate = summary["rates"][name]
        assert rate["rate"] == pytest.approx(count / n, abs=1e-4)
        assert rate["wilson95"] == pytest.approx(list(wilson(count, n)), abs=1e-4)
    # The tiny space's trolley never turns far: its hook faces the robot in every trial.
    ran = [r for r in rows if r["outcome"] != "error"]
    facing = summary["hook_facing"]
    assert (facing["trials"], facing["turned_away"]) == (len(ran), 0) if ran else facing is None
    return summary


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    code = main(_sweep("--space", str(TINY), "--trials", "2", "--output", str(out), "--seed",
                       "3", "--jobs", "2"))
    return code, out


@pytest.mark.slow
def test_tiny_sweep_local(local_sweep, capsys):
    code, out = local_sweep
    assert code == 0
    _check_summary(out, 2)
    for k in range(2):
        files = sorted(p.name for p in (out / "trials" / str(k)).iterdir())
        assert files == ["metrics.json", "result.json", "scenario.yaml"]
    rows = _table(out)
    assert [r["trial"] for r in rows] == ["0", "1"]
    assert all(r["outcome"] in ("loaded", "aborted", "contact", "missed") for r in rows)
    for r in rows:  # sampled values and flattened metrics side by side
        assert float(r["swing_amplitude_deg"]) <= 3.0
        assert r["ee_error_mm.max"] and r["angle_rmse_deg.z"] and r["theta_error_deg.1"]
    for name in ("outcome_vs_amplitude", "outcome_vs_load", "outcome_vs_latency",
                 "tool_error_hist"):
        assert (out / f"{name}.png").stat().st_size > 1000


@pytest.mark.slow
def test_trial_reproduces_alone_with_simulate(local_sweep, tmp_path):
    _, out = local_sweep
    trial = out / "trials" / "1"
    # As a user would run it: a fresh process with numba's default threads.
    subprocess.run([sys.executable, "-m", "drake_swing.apps.cli", "simulate", "--experiment",
                    "scenario", "--scenario", str(trial / "scenario.yaml"), "--output",
                    str(tmp_path), "--no-progress", "--no-meshcat"], check=False,
                   capture_output=True, timeout=600)
    alone = json.loads((tmp_path / "metrics.json").read_text())["experiments"]["scenario"]
    swept = json.loads((trial / "metrics.json").read_text())
    for key in ("wall_time_s", "realtime_factor", "estimator_ms"):
        alone.pop(key), swept.pop(key)
    assert alone == swept


def _ray_trial_workers(ancestor: int) -> list[int]:
    """Ray workers running run_trial (process title ray::run_trial) started under `ancestor`."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            if not entry.name.isdigit() or not (entry / "cmdline").read_bytes().startswith(
                    b"ray::run_trial"):
                continue
            pid = int(entry.name)
            while pid > 1 and pid != ancestor:
                pid = int((Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1]).split()[1])
            if pid == ancestor:
                found.append(int(entry.name))
        except (FileNotFoundError, ProcessLookupError, ValueError):
            pass
    return found


@pytest.mark.slow
def test_tiny_sweep_on_ray_survives_a_killed_worker_with_the_same_table(local_sweep, tmp_path):
    pytest.importorskip("ray")
    _, local = local_sweep
    out = tmp_path / "ray"
    proc = _start(_sweep("--space", str(TINY), "--trials", "2", "--output", str(out), "--seed",
                         "3", "--ray", "local", "--jobs", "2"))
    # One worker, mid-trial (still titled ray::run_trial).
    victims = _kill_workers_and_finish(proc, lambda: _ray_trial_workers(proc.pid)[:1], 300,
                                       2.0, "a Ray task")
    _check_summary(out, 2)
    # Ray ran the killed trial again, elsewhere; a trial is deterministic, so the table is the
    # local pool's: same seed, same table, whichever executor.
    workers = [json.loads((out / "trials" / str(k) / "result.json").read_text())["worker"]
               for k in range(2)]
    assert victims and not any(w.endswith(f":{victims[0]}") for w in workers)
    assert _table(out) == _table(local)


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def _workers(pid: int) -> list[int]:
    """The sweep's pool workers (not multiprocessing's resource tracker)."""
    found = []
    for child in _children(pid):
        try:
            if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                found.append(child)
        except FileNotFoundError:
            pass
    return found


def _alive(pid: int) -> bool:
    try:  # a zombie (state Z) has exited; whoever adopted it may not have reaped it yet
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _start(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "drake_swing.apps.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _kill_workers_and_finish(proc, victims, timeout: float, settle_s: float,
                             what: str) -> list[int]:
    """Waits for `victims()` (worker pids), lets them run `settle_s` into their trial, kills
    them, and requires the sweep to finish anyway (exit code 0); returns the killed pids."""
    try:
        _wait_for(victims, timeout, what)
        time.sleep(settle_s)  # into the trial (imports, diagram, closed loop)
        killed = victims()
        for pid in killed:
            os.kill(pid, signal.SIGKILL)
        proc.wait(600)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, proc.stdout.read().decode()
    return killed


def _wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


@pytest.mark.slow
def test_resume_after_the_sweep_is_killed(local_sweep, tmp_path):
    _, local = local_sweep
    out = tmp_path / "out"
    args = _sweep("--space", str(TINY), "--trials", "3", "--output", str(out), "--seed", "3",
                  "--jobs", "1")
    proc = _start(args)
    try:
        _wait_for(lambda: (out / "trials" / "0" / "result.json").exists(), 300, "trial 0")
        workers = _workers(proc.pid)
        proc.kill()  # no chance to clean up: only the trial in flight may be lost
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    # The orphaned worker notices and exits instead of finishing its trial for nobody.
    _wait_for(lambda: not any(_alive(w) for w in workers), 30, "the orphaned workers to exit")
    first = (out / "trials" / "0" / "result.json").read_text()
    assert main(args) == 2  # DIR holds a sweep: needs --resume
    assert main(args + ["--resume"]) == 0
    assert (out / "trials" / "0" / "result.json").read_text() == first  # not re-run
    _check_summary(out, 3)
    rows = _table(out)
    assert [r["trial"] for r in rows] == ["0", "1", "2"]
    # Trials 0 and 1 are the local sweep's: a trial depends on (seed, index), not on N.
    assert rows[:2] == _table(local)
    assert not [p for p in (out / "trials").iterdir() if p.name.startswith(".")]


@pytest.mark.slow
def test_a_killed_worker_is_retried(tmp_path):
    out = tmp_path / "out"
    proc = _start(_sweep("--space", str(TINY), "--trials", "2", "--output", str(out),
                         "--jobs", "1"))
    _kill_workers_and_finish(proc, lambda: _workers(proc.pid), 120, 3.0, "a worker")
    rows = list(csv.DictReader(open(out / "trials.csv")))
    assert [r["trial"] for r in rows] == ["0", "1"]
    # The trial in flight ran again (or, had it died twice, would be an error saying so).
    retried = [r for r in rows if r["attempts"] == "2"]
    assert len(retried) == 1
    assert retried[0]["outcome"] in ("loaded", "aborted", "contact", "missed")


@pytest.mark.slow
def test_a_failing_trial_is_an_error_with_its_message(tmp_path):
    # 30 deg about x on top of the rest tilt: the trial's scenario fails validation in the worker.
    space = _space(tmp_path, TINY.read_text().replace(
        "amplitude_deg: !Uniform {min: 0.0, max: 3.0}", "amplitude_deg: 30.0\n"
        "  direction_deg: 0.0"))
    out = tmp_path / "out"
    assert main(_sweep("--space", str(space), "--trials", "1", "--output", str(out),
                       "--jobs", "1")) == 0
    summary = _check_summary(out, 1)
    assert summary["outcomes"]["error"] == 1
    assert "trolley.initial_angles_deg" in summary["errors"]["0"]
    result = json.loads((out / "trials" / "0" / "result.json").read_text())
    assert result["outcome"] == "error" and "within +-30 deg" in result["message"]
    assert (out / "trials" / "0" / "scenario.yaml").is_file()


@pytest.mark.slow
def test_a_trial_past_its_timeout_is_an_error(tmp_path):
    space = _space(tmp_path, TINY.read_text().replace("trial_timeout_s: 300.0",
                                                      "trial_timeout_s: 0.5"))
    out = tmp_path / "out"
    assert main(_sweep("--space", str(space), "--trials", "1", "--output", str(out),
                       "--jobs", "1")) == 0
    result = json.loads((out / "trials" / "0" / "result.json").read_text())
    assert result["outcome"] == "error" and result["message"].startswith("timeout")


@dataclass
class _Done:
    outcome: str = "loaded"


def _swallowing(catch: type[BaseException], seconds: float, log: dict,
                times: int | None = None) -> Callable:
    """A run_experiment that waits `seconds` catching `catch` (`times` times at most), then
    reports a loaded part; `log` says whether it started and whether it finished."""
    def run(*args: object, **kwargs: object) -> tuple[_Done, None]:
        log["started"] = True
        wait_catching(catch, seconds, times)  # as tqdm's `except Exception` does
        log["finished"] = True
        return _Done(), None
    return run


@pytest.mark.parametrize("catch, stopped", [(Exception, True), (BaseException, False)],
                         ids=["except-Exception", "bare-except"])
def test_a_timeout_a_library_catches_is_still_a_timeout(monkeypatch, catch, stopped):
    """The alarm can land in a library's own try (CI: tqdm's); the trial is still an error."""
    from drake_swing import scenario
    from drake_swing.apps import simulate
    from drake_swing.sweeps.executors import TrialTask, run_trial

    log: dict = {}
    # Nothing but the fake between the alarm's arming and its firing.
    monkeypatch.setattr(scenario, "load_scenario", lambda **kwargs: None)
    monkeypatch.setattr(simulate, "run_experiment", _swallowing(catch, 2.0, log))
    result = run_trial(TrialTask(0, "{}", timeout_s=0.2))
    # `except Exception` lets the alarm through; what catches everything runs on to its end.
    assert log["started"] and ("finished" not in log) == stopped
    assert result.outcome == "error" and result.message.startswith("timeout"), result


def test_an_alarm_swallowed_once_fires_again_and_stops_the_trial(monkeypatch):
    from drake_swing import scenario
    from drake_swing.apps import simulate
    from drake_swing.sweeps.executors import ALARM_REPEAT_S, TrialTask, run_trial

    log: dict = {}
    monkeypatch.setattr(scenario, "load_scenario", lambda **kwargs: None)
    # Waits 30 s unless interrupted; it swallows only the first alarm.
    monkeypatch.setattr(simulate, "run_experiment",
                        _swallowing(BaseException, 30 * ALARM_REPEAT_S, log, times=1))
    result = run_trial(TrialTask(0, "{}", timeout_s=0.2))
    assert log["started"] and "finished" not in log  # the second alarm stopped it
    assert result.outcome == "error" and result.message.startswith("timeout"), result


def test_unreachable_ray_address_is_one_line(tmp_path, capsys):
    pytest.importorskip("ray")
    out = tmp_path / "out"
    assert main(_sweep("--space", str(TINY), "--trials", "1", "--output", str(out),
                       "--ray", "127.0.0.1:1")) == 2
    err = capsys.readouterr().err
    assert "--ray 127.0.0.1:1" in err and "ray start --head" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_a_worker_compiles_parallel_kernels_after_numba_started():
    """A spawned worker may import numba before the pool's initializer runs (spawn imports the
    parent's main module, the CLI): a fresh parallel kernel must still compile there."""
    code = """
import os
import numba
import numpy as np
from drake_swing.sweeps import executors
numba.set_num_threads(1)  # numba's threads now run
executors._init_worker(os.getppid())

@numba.njit(parallel=True)
def total(a):
    s = 0.0
    for i in numba.prange(a.size):
        s += a[i]
    return s

print(total(np.ones(8)))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "8.0"


def test_accuracy_summary_counts_each_goal_over_the_trials_that_ran():
    from drake_swing.sweeps.results import accuracy, table

    rows = [{"theta_error_deg.1": -0.05, "angle_rmse_deg.z": 0.3},
            {"theta_error_deg.1": 0.2, "angle_rmse_deg.z": 0.05},
            {"theta_error_deg.1": 0.08, "angle_rmse_deg.z": float("nan")},
            {"outcome": "error"}]
    a = accuracy(rows)
    assert a["theta_error_deg.1"] == {"median": 0.08, "max": 0.2, "goal": 0.1, "trials": 3,
                                      "within_goal": 2}
    assert a["angle_rmse_deg.z"]["trials"] == 2 and a["angle_rmse_deg.z"]["within_goal"] == 1
    assert a["theta_error_deg.2"] is None
    summary = {"trials": 0, "outcomes": dict.fromkeys(OUTCOMES, 0),
               "rates": {o: {"rate": None, "wilson95": [0, 1]} for o in OUTCOMES},
               "accuracy": a}
    assert "| theta_error_deg.1 | 0.080 | 0.200 | 2 of 3 <= 0.1 |" in table(summary)


def test_retried_aborts_flatten_to_one_text_column():
    flat = flatten_metrics({"retries": 1, "retried_aborts": [
        {"time_s": 7.19, "reason": "abort and retreat: posterior spread"}]})
    assert flat == {"retries": 1,
                    "retried_aborts": "time_s 7.19, reason abort and retreat: posterior spread"}
    assert flatten_metrics({"retried_aborts": []}) == {"retried_aborts": ""}


def test_hook_facing_counts_loaded_only_where_the_true_hook_faced_the_robot():
    from drake_swing.sweeps.results import hook_facing, table

    rows = [{"outcome": "loaded", "approach_open_s": 8.0},
            {"outcome": "aborted", "approach_open_s": 0.0},  # turned away throughout
            {"outcome": "aborted", "approach_open_s": 0.4},  # faced, but no go: counts
            {"outcome": "error"}]  # no metrics: not counted
    f = hook_facing(rows)
    assert (f["trials"], f["turned_away"], f["facing"], f["loaded"]) == (3, 1, 2, 1)
    assert f["rate"] == 0.5 and f["wilson95"] == [round(x, 4) for x in wilson(1, 2)]
    assert hook_facing([{"outcome": "error"}]) is None
    summary = {"trials": 4, "outcomes": dict.fromkeys(OUTCOMES, 0),
               "rates": {o: {"rate": None, "wilson95": [0, 1]} for o in OUTCOMES},
               "accuracy": {}, "hook_facing": f}
    assert ("Hook turned away from the robot for the whole go window: 1 of 3; loaded where it "
            "faced the robot: 1 of 2 (50.0 %") in table(summary)
