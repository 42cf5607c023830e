"""Hardware camera sources: recording and deterministic replay, OpenCV capture, bad specs."""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from drake_swing.apps.run import CONTROL_RT_PRIORITY
from drake_swing.hardware.cameras import (
    CameraSpecError,
    FrameRecorder,
    OpenCvCameraSource,
    RecordingError,
    ReplayCameraSource,
    split_capture_specs,
)
from drake_swing.scenario import SimulationConfig, load_scenario
from drake_swing.stations.camera_rig import RIG_DEFAULT_PRIORITY
from drake_swing.stations.hardware_world import build_hardware_world, parse_camera_spec
from drake_swing.stations.simulated_world import build_world
from drake_swing.systems.camera_source import CameraFrame
from drake_swing.systems.estimator import BACKGROUND_PRIORITY_BELOW
from drake_swing.testing.support import small_cameras

SMALL = small_cameras(128, 96) + "camera_timing: {drop_probability: 0.1}\n"
NAMES = ["camera_left", "camera_right"]
SIZES = [(128, 96), (128, 96)]
TICK = SimulationConfig().time_step_s  # the world's camera trigger resolution


def collect(simulator: Simulator, port, context_of, until: float) -> list[tuple]:
    """(first tick seen, seq, t_acquired, t_delivered, images) of every new frame on `port`."""
    frames, last = [], None
    for k in range(1, round(until / TICK) + 1):
        simulator.AdvanceTo(k * TICK)
        frame = port.Eval(context_of(simulator.get_context()))
        if frame is not None and frame.seq != last:
            last = frame.seq
            frames.append((simulator.get_context().get_time(), frame.seq, frame.t_acquired,
                           frame.t_delivered, frame.images))
    return frames


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> tuple[Path, list[tuple]]:
    """0.6 s of the simulated world recorded, and the frames it delivered while recording."""
    scenario = load_scenario(None, SMALL)
    directory = tmp_path_factory.mktemp("recording")
    world = build_world(scenario)
    builder = DiagramBuilder()
    builder.AddSystem(world.diagram)
    home = builder.AddSystem(ConstantVectorSource(np.radians(scenario.robot.home_q_deg)))
    builder.Connect(home.get_output_port(), world.diagram.GetInputPort("q_desired"))
    recorder = builder.AddSystem(FrameRecorder(directory, NAMES, TICK, 0.008))
    builder.Connect(world.diagram.GetOutputPort("camera_frame"),
                    recorder.GetInputPort("camera_frame"))
    builder.Connect(world.diagram.GetOutputPort("q_measured"), recorder.GetInputPort("q_measured"))
    simulator = Simulator(builder.Build())
    world.set_initial_conditions(simulator.get_mutable_context(), scenario)
    port = world.diagram.GetOutputPort("camera_frame")
    frames = collect(simulator, port, world.diagram.GetMyContextFromRoot, 0.6)
    recorder.close()
    return directory, frames


def replay(directory: Path, until: float) -> list[tuple]:
    source = ReplayCameraSource(directory, NAMES, TICK, SIZES)
    simulator = Simulator(source)
    return collect(simulator, source.GetOutputPort("frame"), source.GetMyContextFromRoot, until)


def test_replay_delivers_the_recorded_frames_deterministically(recording) -> None:
    directory, recorded = recording
    first, second = replay(directory, 0.6), replay(directory, 0.6)
    manifest = json.loads((directory / "manifest.json").read_text())
    dropped = sum(image is None for f in recorded for image in f[4])
    print(f"\n{len(recorded)} frames recorded ({dropped} images dropped), "
          f"{len(first)} replayed")
    assert len(recorded) >= 18 and dropped >= 1  # 35 Hz over 0.6 s, with drops to replay
    assert len(manifest["frames"]) == len(recorded)
    for a, b, c in zip(recorded, first, second, strict=True):
        assert a[:4] == b[:4] == c[:4]  # delivered at the same tick, same seq and stamps
        for x, y, z in zip(a[4], b[4], c[4], strict=True):
            if x is None:
                assert y is None and z is None
            else:
                np.testing.assert_array_equal(x, y)
                np.testing.assert_array_equal(y, z)
    q = np.array([f["q_measured"] for f in manifest["frames"]])
    home = np.radians(load_scenario().robot.home_q_deg)
    np.testing.assert_allclose(q, np.tile(home, (len(q), 1)), atol=1e-3)
    states = np.load(directory / "robot_states.npz")
    assert states["q"].shape == (len(states["t"]), 6) and len(states["t"]) >= 70


def test_replay_stats_count_captured_delivered_dropped(recording) -> None:
    directory, recorded = recording
    source = ReplayCameraSource(directory, NAMES, TICK, SIZES)
    simulator = Simulator(source)
    simulator.AdvanceTo(0.6)
    captured, delivered, dropped = source.GetOutputPort("stats").Eval(
        source.GetMyContextFromRoot(simulator.get_context()))
    assert delivered == len(recorded)
    assert dropped == sum(image is None for f in recorded for image in f[4])
    assert captured >= delivered


def _corrupt(directory: Path, tmp_path: Path, edit) -> Path:
    target = tmp_path / "broken"
    shutil.copytree(directory, target)
    manifest = json.loads((target / "manifest.json").read_text())
    result = edit(target, manifest)
    if result is not False:
        (target / "manifest.json").write_text(json.dumps(manifest))
    return target


def _drop_manifest(target: Path, manifest: dict) -> bool:
    (target / "manifest.json").unlink()
    return False


def _bad_json(target: Path, manifest: dict) -> bool:
    (target / "manifest.json").write_text("{not json")
    return False


def _missing_image(target: Path, manifest: dict) -> None:
    name = next(i for i in manifest["frames"][3]["images"] if i is not None)
    (target / name).unlink()


def _rename_camera(target: Path, manifest: dict) -> None:
    manifest["camera_names"] = ["left", "right"]


def _out_of_order(target: Path, manifest: dict) -> None:
    manifest["frames"][5]["t_delivered"] = manifest["frames"][4]["t_delivered"] - 0.01
    manifest["frames"][5]["t_acquired"] = manifest["frames"][5]["t_delivered"] - 0.02


def _wrong_format(target: Path, manifest: dict) -> None:
    manifest["format"] = "something else"


def _lacks_times(target: Path, manifest: dict) -> None:
    del manifest["frames"][2]["t_acquired"]


def _other_size(target: Path, manifest: dict) -> None:
    manifest["image_sizes"] = [[64, 48], [64, 48]]


def _acquired_out_of_order(target: Path, manifest: dict) -> None:
    manifest["frames"][6]["t_acquired"] = manifest["frames"][5]["t_acquired"]


def _repeated_seq(target: Path, manifest: dict) -> None:
    manifest["frames"][4]["seq"] = manifest["frames"][3]["seq"]


def _bad_sizes(target: Path, manifest: dict) -> None:
    manifest["image_sizes"] = [[128]]


@pytest.mark.parametrize("edit, message", [
    (_drop_manifest, "has no manifest.json: replay a directory written by FrameRecorder"),
    (_bad_json, "manifest.json is not valid JSON"),
    (_wrong_format, "'format' must be 'drake-swing recording'"),
    (_rename_camera, r"camera_names \['left', 'right'\] differ from the scenario's cameras"),
    (_missing_image, r"frames\[3\].images\[\d\]: file frames/000003_camera_\w+.png is missing"),
    (_out_of_order, r"frames\[5\]: t_delivered .* is before the previous frame's"),
    (_lacks_times, r"frames\[2\] lacks t_acquired"),
    (_other_size, "camera_left was recorded at 64x48 but the scenario's calibration is 128x96"),
    (_acquired_out_of_order, r"frames\[6\]: t_acquired .* is not after the previous frame's"),
    (_repeated_seq, r"frames\[4\].seq \d+ is not after the previous frame's \d+"),
    (_bad_sizes, r"'image_sizes' must list \[width, height\] .* for each of the 2 cameras"),
], ids=["no-manifest", "bad-json", "format", "names", "missing-image", "order", "fields",
        "size", "acquired-order", "repeated-seq", "bad-sizes"])
def test_malformed_recording_says_what_to_fix(recording, tmp_path, edit, message) -> None:
    target = _corrupt(recording[0], tmp_path, edit)
    with pytest.raises(RecordingError, match=message):
        ReplayCameraSource(target, NAMES, TICK, SIZES)


def _cut_short(directory: Path, tmp_path: Path, frames: int, torn: bool) -> Path:
    """The recording as a crash after `frames` saved frames would leave it: the start
    manifest (complete false), the index up to there, maybe half a line more."""
    target = tmp_path / "crashed"
    shutil.copytree(directory, target)
    manifest = json.loads((target / "manifest.json").read_text())
    lines = (target / "frames.jsonl").read_text().splitlines(keepends=True)
    assert len(lines) == len(manifest["frames"])  # the index has every frame, in order
    text = "".join(lines[:frames]) + (lines[frames][:17] if torn else "")
    (target / "frames.jsonl").write_text(text)
    manifest.update(complete=False, frames=[])
    (target / "manifest.json").write_text(json.dumps(manifest))
    (target / "robot_states.npz").unlink()
    return target


@pytest.mark.parametrize("torn", [False, True], ids=["whole-lines", "torn-last-line"])
def test_recording_cut_short_replays_up_to_the_crash(recording, tmp_path, torn) -> None:
    directory, recorded = recording
    target = _cut_short(directory, tmp_path, 9, torn)
    replayed = replay(target, 0.6)
    assert [f[1:4] for f in replayed] == [f[1:4] for f in recorded[:9]]


def test_recorder_writes_a_start_manifest_and_the_index_as_it_goes(tmp_path) -> None:
    recorder = FrameRecorder(tmp_path, ["a"], TICK, 0.008)
    context = recorder.CreateDefaultContext()
    recorder.get_input_port(1).FixValue(context, np.zeros(6))
    image = np.zeros((16, 16), np.uint8)
    for seq in range(3):
        frame = CameraFrame(seq, 0.01 * seq, 0.01 * seq + 0.005, ("a",), (image,))
        recorder.get_input_port(0).FixValue(context, frame)
        recorder._record_frame(context)  # what its periodic publish event runs
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["complete"] is False and manifest["frames"] == []
    assert manifest["image_sizes"] == [[16, 16]]
    recorder.close()
    lines = (tmp_path / "frames.jsonl").read_text().splitlines()
    assert [json.loads(line)["seq"] for line in lines] == [0, 1, 2]
    final = json.loads((tmp_path / "manifest.json").read_text())
    assert final["complete"] is True and [f["seq"] for f in final["frames"]] == [0, 1, 2]


def test_missing_replay_directory_is_named(tmp_path) -> None:
    with pytest.raises(RecordingError, match="replay directory .*nowhere does not exist"):
        ReplayCameraSource(tmp_path / "nowhere", NAMES, TICK, SIZES)


# ---------------------------------------------------------------------------- OpenCV


def write_video(path: Path, frames: int, fps: float, size: tuple[int, int]) -> Path:
    """An MJPG .avi whose frame k is a flat grey of 40 + 4 k (so order is visible)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for k in range(frames):
        writer.write(np.full((size[1], size[0], 3), 40 + 4 * k, np.uint8))
    writer.release()
    return path


def run_live(source: OpenCvCameraSource, until: float) -> list[tuple]:
    simulator = Simulator(source)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    simulator.ResetStatistics()
    try:
        return collect(simulator, source.GetOutputPort("frame"), source.GetMyContextFromRoot,
                       until)
    finally:
        source.close()


def test_opencv_source_delivers_a_video_file_with_increasing_stamps(tmp_path) -> None:
    video = write_video(tmp_path / "left.avi", 40, 50.0, (128, 96))
    source = OpenCvCameraSource([str(video)], NAMES[:1], TICK, SIZES[:1])
    frames = run_live(source, 0.5)
    t_acquired = np.array([f[2] for f in frames])
    brightness = np.array([f[4][0].mean() for f in frames])
    intervals = np.diff(t_acquired)
    print(f"\n{len(frames)} frames in 0.5 s, interval {1e3 * intervals.mean():.2f} +- "
          f"{1e3 * intervals.std():.2f} ms, delivery lag "
          f"{1e3 * np.mean([f[3] - f[2] for f in frames]):.2f} ms")
    assert 18 <= len(frames) <= 27  # 50 frames/s, read at the file's rate
    assert np.all(intervals > 0)
    assert intervals.mean() == pytest.approx(0.020, rel=0.25)
    assert all(f[2] <= f[3] <= f[0] + 1e-9 for f in frames)  # stamped before delivered
    assert all(f[4][0].dtype == np.uint8 and f[4][0].shape == (96, 128) for f in frames)
    assert np.all(np.diff(brightness) > 0)  # in file order, none repeated
    assert [f[1] for f in frames] == list(range(len(frames)))


def test_opencv_source_groups_two_cameras_into_one_frame(tmp_path) -> None:
    specs = [str(write_video(tmp_path / f"{name}.avi", 30, 40.0, (128, 96))) for name in NAMES]
    source = OpenCvCameraSource(split_capture_specs(",".join(specs)), NAMES, TICK, SIZES,
                                max_skew_s=0.01)
    frames = run_live(source, 0.4)
    complete = [f for f in frames if all(image is not None for image in f[4])]
    assert len(frames) >= 10
    assert len(complete) >= 0.8 * len(frames)
    for f in complete:  # the two files are identical: images of one frame match
        assert abs(float(f[4][0].mean()) - float(f[4][1].mean())) < 3.0


@pytest.mark.parametrize("specs, message", [
    (["/nonexistent/left.avi"], r"camera 0 \(camera_left, spec '/nonexistent/left.avi'\): "
                                r"OpenCV camera spec '/nonexistent/left.avi': no such video file"),
    (["7"], r"camera 0 \(camera_left, spec '7'\): cannot open device '7'"),
    (["videotestsrc ! appsink"], "needs an OpenCV built with GStreamer"),
    ([""], "empty OpenCV camera spec"),
], ids=["no-file", "no-device", "gstreamer", "empty"])
def test_bad_opencv_spec_is_an_error_naming_it(specs, message) -> None:
    with pytest.raises(CameraSpecError, match=message):
        OpenCvCameraSource(specs, NAMES[:1], TICK, SIZES[:1])


def test_not_a_video_and_wrong_count_and_wrong_size(tmp_path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a video")
    with pytest.raises(CameraSpecError, match=r"cannot open file '.*notes.txt'"):
        OpenCvCameraSource([str(text)], NAMES[:1], TICK, SIZES[:1])
    with pytest.raises(CameraSpecError, match="gives 1 camera.* but the scenario has 2"):
        OpenCvCameraSource([str(text)], NAMES, TICK, SIZES)
    small = write_video(tmp_path / "small.avi", 10, 50.0, (64, 48))
    source = OpenCvCameraSource([str(small)], NAMES[:1], TICK, SIZES[:1])
    with pytest.raises(CameraSpecError, match="delivers 64x48 images but the scenario's "
                                              "calibration of camera_left is 128x96"):
        run_live(source, 0.3)


@pytest.mark.parametrize("spec", ["bogus", "replay:", "opencv:", "usb:0"])
def test_bad_camera_spec_names_it(spec) -> None:
    with pytest.raises(CameraSpecError, match=f"camera spec '{spec}': expected sim, "
                                              r"sim:PRIORITY, replay:DIR or opencv:SPEC\[,SPEC\]"):
        parse_camera_spec(spec)


def test_the_camera_rigs_priority_stays_below_the_control_loops() -> None:
    assert parse_camera_spec("sim") == ("sim", "")
    assert parse_camera_spec("sim:60") == ("sim", "60")
    assert parse_camera_spec("sim:0") == ("sim", "0")  # normal scheduling
    for spec in ("sim:70", "sim:-1", "sim:high", "sim:"):
        with pytest.raises(CameraSpecError, match=f"camera spec '{spec}': the camera rig's "
                                                  "SCHED_FIFO priority must be an integer 1-69"):
            parse_camera_spec(spec)


def test_the_camera_rig_runs_between_the_background_step_and_the_control_loop() -> None:
    # The dry run's cameras stand for hardware: the filter step that waits for their frames
    # must not hold them up, and they must not hold up the cycle (README "Live run").
    worker = CONTROL_RT_PRIORITY - BACKGROUND_PRIORITY_BELOW
    assert worker < RIG_DEFAULT_PRIORITY < CONTROL_RT_PRIORITY
    rig = build_hardware_world(load_scenario(None, SMALL), "127.0.0.1", "sim").camera_rig
    assert rig is not None and rig.rt_priority == RIG_DEFAULT_PRIORITY
    assert build_hardware_world(load_scenario(None, SMALL), "127.0.0.1",
                                "sim:0").camera_rig.rt_priority == 0


def test_hardware_world_rejects_a_bad_spec_before_connecting() -> None:
    scenario = load_scenario(None, SMALL)
    with pytest.raises(CameraSpecError, match="/nonexistent/cam.avi"):
        build_hardware_world(scenario, "127.0.0.1", "opencv:/nonexistent/cam.avi,1")
    with pytest.raises(RecordingError, match="does not exist"):
        build_hardware_world(scenario, "127.0.0.1", "replay:/nonexistent/recording")


def test_capture_specs_split_on_commas_or_semicolons() -> None:
    assert split_capture_specs("0,1") == ["0", "1"]
    pipeline = "v4l2src ! video/x-raw,format=GRAY8 ! appsink"
    assert split_capture_specs(f"{pipeline};{pipeline}") == [pipeline, pipeline]
