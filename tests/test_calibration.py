"""Camera calibration: rendered chessboard images on the UR5 -> intrinsics and camera poses.

One set of 26 images per scenario camera is rendered by Drake (the station's cameras, the board
on tool0); camera_left's views give joint angles, camera_right's the UR controller's TCP pose,
so both pose inputs are exercised.
"""

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from pydrake.math import RollPitchYaw, RotationMatrix

from drake_swing.apps.cli import main
from drake_swing.calibration.camera_file import cameras_from_file, load_camera_file
from drake_swing.calibration.chessboard import (
    MANIFEST_NAME,
    _canonical_order,
    calibrate,
    find_corners,
    load_manifest,
    read_grey,
)
from drake_swing.math.pinhole import project_opencv
from drake_swing.scenario import load_scenario
from drake_swing.stations.cameras import camera_model
from drake_swing.testing.calibration_renders import (
    RENDER_BOARD,
    board_mount,
    render_calibration_set,
)
from drake_swing.testing.ur_kinematics import tcp_pose

pytestmark = pytest.mark.slow  # renders calibration images


def _angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R_a.T @ R_b) - 1) / 2, -1.0, 1.0))))


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


@pytest.fixture(scope="module")
def rendered(scenario, tmp_path_factory) -> Path:
    directory = tmp_path_factory.mktemp("calibration_set")
    manifest_path = render_calibration_set(scenario, directory)
    manifest = json.loads(manifest_path.read_text())
    for view in manifest["cameras"][1]["views"]:
        view["tcp_pose"] = tcp_pose(np.radians(view.pop("q_deg"))).tolist()
    manifest_path.write_text(json.dumps(manifest, indent=1))
    return directory


def _variant(rendered: Path, tmp_path: Path, edit) -> Path:
    """A copy of the rendered set with its manifest changed by `edit(manifest)`."""
    directory = tmp_path / "set"
    shutil.copytree(rendered, directory)
    path = directory / MANIFEST_NAME
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))
    return directory


def _left_only(manifest: dict) -> None:
    manifest["cameras"] = manifest["cameras"][:1]


def test_rendered_set_calibrates_to_the_true_cameras(rendered, scenario, tmp_path, capsys):
    output = tmp_path / "cameras.yaml"
    assert main(["calibrate", "--images", str(rendered), "--output", str(output)]) == 0
    assert "camera file" in capsys.readouterr().out
    cameras = load_camera_file(output)
    document = yaml.safe_load(output.read_text())
    assert [c["name"] for c in document["cameras"]] == [c.name for c in scenario.cameras]
    for cam, entry, config in zip(cameras, document["cameras"], scenario.cameras, strict=True):
        true = camera_model(config)
        fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
        errors = np.array([fx, fy, cx, cy]) / [*config.focal_px, *config.principal_point_px] - 1
        (R, p), (R_true, p_true) = cam.X_WC, true.X_WC
        position_mm = 1000 * np.linalg.norm(p - p_true)
        angle_deg = _angle_deg(R, R_true)
        d = entry["diagnostics"]
        park_mm = 1000 * np.linalg.norm(np.array(d["park_martin_p_WC"]) - p_true)
        park_deg = _angle_deg(np.array(d["park_martin_R_WC"]), R_true)
        mount_mm = 1000 * np.linalg.norm(np.array(d["p_GT"])
                                         - board_mount(RENDER_BOARD).translation())
        print(f"\n{config.name}: fx fy cx cy {fx:.2f} {fy:.2f} {cx:.2f} {cy:.2f} px "
              f"(rel. errors {', '.join(f'{e:+.2e}' for e in errors)}); "
              f"p_WC off {position_mm:.3f} mm, R_WC off {angle_deg:.4f} deg "
              f"(1-sigma {np.linalg.norm(d['p_WC_std_mm']):.3f} mm, {d['R_WC_std_deg']:.4f} deg); "
              f"Zhang + Park-Martin alone: {park_mm:.2f} mm, {park_deg:.3f} deg; "
              f"board mount off {mount_mm:.3f} mm; RMS Zhang {d['zhang_rms_px']:.3f}, "
              f"chain {d['handeye_rms_px']:.3f} -> {d['refined_rms_px']:.3f} px")
        assert np.all(np.abs(errors) < 0.01), errors
        assert position_mm < 2.0 and angle_deg < 0.1, (position_mm, angle_deg)
        assert park_mm < 15.0 and park_deg < 0.5  # the initial estimate is already close
        assert mount_mm < 1.0
        assert d["images_used"] == 26 and d["images_skipped"] == []
    # The estimator's calibration: the same cameras, in the scenario's order. The fitted k1, k2
    # (the rendered lens has none) extrapolate to ~1.7 px at the image corners, which no board
    # view reaches; this check is about the order, so it allows 2 px.
    for a, b in zip(cameras_from_file(output, scenario, max_distortion_px=2.0), cameras,
                    strict=True):
        np.testing.assert_array_equal(a.K, b.K)
        np.testing.assert_array_equal(a.R_CW, b.R_CW)


def test_corners_come_in_the_board_frame_order(rendered):
    grey = read_grey(rendered / "camera_left" / "00.png")
    h, w = grey.shape
    uv = find_corners(grey, RENDER_BOARD)
    grid = uv.reshape(RENDER_BOARD.rows, RENDER_BOARD.cols, 2)
    # Whichever outer corner a detector starts from, the order becomes T's ...
    for order in (grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]):
        np.testing.assert_array_equal(_canonical_order(order, grey), grid)
    # ... and it follows the board, not the image, when the image is turned.
    uv_turned = find_corners(cv2.rotate(grey, cv2.ROTATE_180), RENDER_BOARD)
    assert np.abs(uv_turned - ([w - 1, h - 1] - uv)).max() < 0.05


def test_projection_matches_opencv():
    rng = np.random.default_rng(1)
    points = rng.uniform(-0.3, 0.3, (20, 3))
    rvec, tvec = rng.normal(0, 0.3, 3), np.array([0.05, -0.02, 1.5])
    K = np.array([[1100.0, 0, 511.5], [0, 1090.0, 383.5], [0, 0, 1]])
    distortion = np.array([-0.2, 0.1, 1e-3, -2e-3, 0.01])
    expected, _ = cv2.projectPoints(points, rvec, tvec, K, distortion)
    actual = project_opencv(points, cv2.Rodrigues(rvec)[0][None], tvec[None], K, distortion)[0]
    assert np.abs(actual - expected.reshape(-1, 2)).max() < 1e-9


def test_missing_or_unreadable_manifest(tmp_path):
    with pytest.raises(ValueError, match="is not a directory"):
        calibrate(tmp_path / "nowhere")
    with pytest.raises(ValueError, match=r"calibration\.json: no such file"):
        calibrate(tmp_path)
    (tmp_path / MANIFEST_NAME).write_text("{")
    with pytest.raises(ValueError, match=r"calibration\.json: not valid JSON"):
        calibrate(tmp_path)


def test_missing_image_is_named(rendered, tmp_path):
    directory = _variant(rendered, tmp_path, lambda m: m["cameras"][0]["views"][3].update(
        image="camera_left/99.png"))
    with pytest.raises(ValueError, match=r"cameras\[0\]\.views\[3\]\.image: .*99\.png: no such "
                                         r"file; copy the image there"):
        load_manifest(directory)


def _set(path: list, value):
    def edit(m: dict) -> None:
        node = m
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


@pytest.mark.parametrize("edit, message", [
    (_set(["cameras", 0, "views", 0, "q_deg"], [0.0] * 5),
     r"cameras\[0\]\.views\[0\]\.q_deg: must be a list of 6 finite numbers"),
    (_set(["cameras", 1, "views", 2, "q_deg"], [0.0] * 6),
     r"cameras\[1\]\.views\[2\]: needs exactly one of q_deg and tcp_pose"),
    (_set(["boardd"], {}), r"boardd: is unknown; .* takes board, cameras"),
    (_set(["board", "inner_corners"], [8, 6]), r"board\.inner_corners: \[8, 6\] looks the same "
                                               r"turned by 180 deg; use a board with one odd"),
    (_set(["board", "square_m"], 0), r"board\.square_m: must be a number > 0"),
    (_set(["cameras", 1, "name"], "camera_left"), r"cameras\[1\]\.name: 'camera_left' is empty, "
                                                  r"not a string or repeated"),
    (_set(["robot", "ee_frame"], "flange"), r"robot\.ee_frame: the UR5 model .* has no frame "
                                            r"'flange'"),
    (_set(["distortion_model"], "fisheye"), r"distortion_model: 'fisheye' is unknown"),
    (_set(["min_images"], 27), r"cameras\[0\]\.views: camera 'camera_left' has 26 images, fewer "
                               r"than min_images = 27; take more pictures"),
])
def test_inconsistent_manifest_names_the_field(rendered, tmp_path, edit, message):
    with pytest.raises(ValueError, match=message):
        load_manifest(_variant(rendered, tmp_path, edit))


def test_board_not_found_names_the_image(rendered, tmp_path):
    directory = _variant(rendered, tmp_path, _left_only)
    cv2.imwrite(str(directory / "camera_left" / "03.png"), np.full((768, 1024), 200, np.uint8))
    with pytest.raises(ValueError, match=r"03\.png: no 9 x 6 chessboard found .* set "
                                         r"skip_undetected: true"):
        calibrate(directory)
    # Skipping it leaves 25 images, fewer than asked for.
    manifest = json.loads((directory / MANIFEST_NAME).read_text())
    manifest.update(skip_undetected=True, min_images=26)
    (directory / MANIFEST_NAME).write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"camera 'camera_left': only 25 usable images, fewer "
                                         r"than min_images = 26 \(no board found in 03\.png\)"):
        calibrate(directory)


def test_image_of_the_wrong_size_is_named(rendered, tmp_path):
    directory = _variant(rendered, tmp_path, _set(["cameras", 0, "width"], 1000))
    with pytest.raises(ValueError, match=r"00\.png: is 1024 x 768 px but camera 'camera_left' is "
                                         r"1000 x 768"):
        calibrate(directory)


def test_poses_paired_with_the_wrong_images_are_detected(rendered, tmp_path):
    def shuffle(m: dict) -> None:
        _left_only(m)
        views = m["cameras"][0]["views"]
        poses = [v["q_deg"] for v in views]
        for view, q in zip(views, poses[1:] + poses[:1], strict=True):
            view["q_deg"] = q
    with pytest.raises(ValueError, match=r"the robot poses do not explain the images: .* check "
                                         r"that each image has its own pose"):
        calibrate(_variant(rendered, tmp_path, shuffle))


def test_robot_rotations_about_one_axis_are_rejected(rendered, tmp_path):
    def same_pose(m: dict) -> None:
        _left_only(m)
        for view in m["cameras"][0]["views"]:
            view["q_deg"] = m["cameras"][0]["views"][0]["q_deg"]
    with pytest.raises(ValueError, match=r"orientations hardly differ.* tilt the board 20-40 deg"):
        calibrate(_variant(rendered, tmp_path, same_pose))


def test_views_that_reproject_badly_are_named_or_skipped(rendered, tmp_path):
    def strict(m: dict) -> None:
        _left_only(m)
        m["max_view_rms_px"] = 0.01
    with pytest.raises(ValueError, match=r"corners reproject with RMS > max_view_rms_px = 0\.01 px "
                                         r"in \d\d\.png .* px, .* remove those images"):
        calibrate(_variant(rendered, tmp_path, strict))

    def lenient(m: dict) -> None:
        _left_only(m)
        m.update(max_view_rms_px=0.2, skip_undetected=True)
    (result,) = calibrate(_variant(rendered, tmp_path / "lenient", lenient))
    assert result.images_skipped and len(result.images_used) + len(result.images_skipped) == 26
    assert result.zhang_rms_px < 0.2


def _camera_file(tmp_path: Path, scenario, **changes) -> Path:
    config = scenario.cameras[0]
    R_WC, p_WC = camera_model(config).X_WC
    entry = {"name": config.name, "width": 1024, "height": 768, "focal_px": [1100.0, 1100.0],
             "principal_point_px": [511.5, 383.5], "p_WC": p_WC.tolist(),
             "R_WC": R_WC.tolist()}
    entry.update(changes)
    for key in [k for k, v in entry.items() if v is None]:
        del entry[key]
    path = tmp_path / "cameras.yaml"
    path.write_text(yaml.safe_dump({"cameras": [entry]}))
    return path


@pytest.mark.parametrize("changes, message", [
    ({"p_WC": None}, r"cameras\[0\]: is missing p_WC"),
    ({"R_WC": [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, r"cameras\[0\]\.R_WC: is not a rotation"),
    ({"R_WC": [[1, 0, 0], [0, 1, 0]]}, r"cameras\[0\]\.R_WC: must be 3 rows of 3 numbers"),
    ({"rpy_WC_deg": [0, 0, 0]}, r"cameras\[0\]: needs exactly one of R_WC and rpy_WC_deg"),
    ({"principal_point_px": [1100.0, 383.5]}, r"principal_point_px: .* is outside the 1024 x 768"),
    ({"distortion": [0.1, 0.0]}, r"cameras\[0\]\.distortion: must be a list of 5 finite numbers"),
    ({"focus": 1}, r"cameras\[0\]\.focus: is unknown"),
])
def test_malformed_camera_file_names_the_field(tmp_path, scenario, changes, message):
    with pytest.raises(ValueError, match=message):
        load_camera_file(_camera_file(tmp_path, scenario, **changes))


def test_camera_file_errors_and_orientation_forms(tmp_path, scenario):
    with pytest.raises(ValueError, match=r"no such camera file; run `drake-swing calibrate"):
        load_camera_file(tmp_path / "none.yaml")
    (tmp_path / "bad.yaml").write_text("cameras: [name: x")
    with pytest.raises(ValueError, match=r"bad\.yaml: not valid YAML"):
        load_camera_file(tmp_path / "bad.yaml")
    # rpy_WC_deg is the same camera as R_WC.
    (R_WC,) = [c.R_CW for c in load_camera_file(_camera_file(tmp_path, scenario))]
    rpy = np.degrees(RollPitchYaw(RotationMatrix(R_WC.T)).vector()).tolist()
    (camera,) = load_camera_file(_camera_file(tmp_path, scenario, R_WC=None, rpy_WC_deg=rpy))
    assert np.abs(camera.R_CW - R_WC).max() < 1e-12


def test_cameras_from_file_checks_the_scenario(tmp_path, scenario):
    # The file holds only camera_left; the scenario also has camera_right.
    with pytest.raises(ValueError, match=r"has no camera 'camera_right' \(scenario cameras\[1\]\)"):
        cameras_from_file(_camera_file(tmp_path, scenario), scenario)
    one = load_scenario(scenario_text="{cameras: [{name: camera_left, p_WC: [-1.774, -0.692, "
                        "1.34], p_WT: [0.0, 0.55, 0.95], width: 1024, height: 768, focal_px: "
                        "[1100.0, 1100.0], principal_point_px: [511.5, 383.5]}]}")
    (camera,) = cameras_from_file(_camera_file(tmp_path, scenario), one)
    np.testing.assert_allclose(camera.R_CW, camera_model(one.cameras[0]).R_CW, atol=1e-12)
    with pytest.raises(ValueError, match=r"camera_left: is 640 x 768 px but the scenario's is "
                                         r"1024 x 768"):
        cameras_from_file(_camera_file(tmp_path, scenario, width=640,
                                       principal_point_px=[319.5, 383.5]), one)
    with pytest.raises(ValueError, match=r"camera_left\.distortion: moves the image border by "
                                         r"up to .* px, more than the 1.0 px"):
        cameras_from_file(_camera_file(tmp_path, scenario, distortion=[-0.1, 0, 0, 0, 0]), one)


def test_cli_reports_bad_input(tmp_path, capsys):
    assert main(["calibrate", "--images", str(tmp_path / "nowhere"), "--output",
                 str(tmp_path / "cameras.yaml")]) == 2
    assert "nowhere: is not a directory" in capsys.readouterr().err
