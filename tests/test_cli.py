"""The command line: simulate, diagram, models, and clear errors."""

import json
from pathlib import Path

from drake_swing.apps.cli import main
from drake_swing.testing.support import small_cameras

SMALL = small_cameras(128, 96, count=1)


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
