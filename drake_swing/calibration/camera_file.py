"""The camera file: the calibration `drake-swing calibrate` writes and the estimator reads.

Written by `run`, read by `load_camera_file` / `cameras_from_file`, YAML:

    cameras:
    - name: camera_left
      width: 1024
      height: 768
      focal_px: [fx, fy]
      principal_point_px: [cx, cy]      # OpenCV's convention: pixel centres at integers
      distortion: [k1, k2, p1, p2, k3]  # optional, default zeros
      p_WC: [x, y, z]                   # optical centre in W, m
      R_WC: [[...], [...], [...]]       # or rpy_WC_deg: [r, p, y] (Drake's RollPitchYaw)
      diagnostics: {...}                # optional, ignored when read

A scenario uses it through `cameras_from_file(path, scenario)`, which returns the cameras in
`scenario.cameras` order for the estimator, in place of the ideal `station.camera_model`s.

Every problem raises ValueError naming the file and field and the fix.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from drake_swing.calibration.fields import fail, integer, mapping, numbers, unique_name
from drake_swing.math.pinhole import PinholeCamera, intrinsics, project_opencv
from drake_swing.scenario import Scenario


@dataclass
class CameraCalibration:
    """One camera's result, and the intermediate Zhang / Park-Martin estimates for comparison."""

    name: str
    width: int
    height: int
    K: np.ndarray
    distortion: np.ndarray  # k1, k2, p1, p2, k3
    X_RC: RigidTransform
    X_WC: RigidTransform
    X_GT: RigidTransform  # the board's mount on the end effector
    zhang_rms_px: float  # step 1: every view posed freely
    handeye_rms_px: float  # step 2: every view posed by the chain X_RC^-1 X_RG_i X_GT
    K_zhang: np.ndarray
    X_WC_park: RigidTransform
    refined_rms_px: float = math.nan  # step 3, the chain after the joint refinement
    p_WC_std_m: np.ndarray | None = None  # step 3: 1-sigma of p_WC along W's axes
    R_WC_std_deg: float = math.nan  # step 3: 1-sigma of the orientation, worst axis
    images_used: list[str] = field(default_factory=list)
    images_skipped: list[str] = field(default_factory=list)

    def pinhole(self) -> PinholeCamera:
        return PinholeCamera.from_pose(self.K, self.X_WC.rotation().matrix(),
                                       self.X_WC.translation(), self.width, self.height)


def _floats(values: object) -> list:
    return np.asarray(values, float).tolist()


def write_camera_file(path: str | Path, calibrations: list[CameraCalibration],
                      source: str = "") -> Path:
    """Writes the camera file (module docstring), with each camera's diagnostics."""
    cameras = []
    for c in calibrations:
        diagnostics = {
            "images_used": len(c.images_used),
            "images_skipped": list(c.images_skipped),
            "zhang_rms_px": c.zhang_rms_px,
            "handeye_rms_px": c.handeye_rms_px,
            "zhang_focal_px": _floats([c.K_zhang[0, 0], c.K_zhang[1, 1]]),
            "zhang_principal_point_px": _floats([c.K_zhang[0, 2], c.K_zhang[1, 2]]),
            "park_martin_p_WC": _floats(c.X_WC_park.translation()),
            "park_martin_R_WC": _floats(c.X_WC_park.rotation().matrix()),
        }
        if not math.isnan(c.refined_rms_px):
            diagnostics.update(refined_rms_px=c.refined_rms_px,
                               p_WC_std_mm=_floats(1000 * c.p_WC_std_m),
                               R_WC_std_deg=c.R_WC_std_deg)
        diagnostics.update(
            rpy_WC_deg=_floats(np.degrees(RollPitchYaw(c.X_WC.rotation()).vector())),
            p_RC=_floats(c.X_RC.translation()), R_RC=_floats(c.X_RC.rotation().matrix()),
            p_GT=_floats(c.X_GT.translation()), R_GT=_floats(c.X_GT.rotation().matrix()))
        cameras.append({
            "name": c.name, "width": c.width, "height": c.height,
            "focal_px": _floats([c.K[0, 0], c.K[1, 1]]),
            "principal_point_px": _floats([c.K[0, 2], c.K[1, 2]]),
            "distortion": _floats(c.distortion),
            "p_WC": _floats(c.X_WC.translation()),
            "R_WC": _floats(c.X_WC.rotation().matrix()),
            "diagnostics": diagnostics,
        })
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = ("# Camera calibration written by `drake-swing calibrate`"
              + (f" from {source}" if source else "") + ".\n"
              "# Frames: W world, C camera (z forward, x right, y down); pixel centres at\n"
              "# integers; distortion [k1, k2, p1, p2, k3]. Read with\n"
              "# drake_swing.calibration.camera_file.\n")
    path.write_text(header + yaml.safe_dump({"cameras": cameras}, sort_keys=False,
                                            default_flow_style=None, width=100))
    return path


@dataclass(frozen=True)
class CameraEntry:
    name: str
    camera: PinholeCamera
    distortion: np.ndarray  # k1, k2, p1, p2, k3


def _rotation(c: dict, where: str) -> np.ndarray:
    if ("R_WC" in c) == ("rpy_WC_deg" in c):
        raise fail(where, "needs exactly one of R_WC and rpy_WC_deg", "give the orientation once")
    if "rpy_WC_deg" in c:
        rpy = np.radians(numbers(c["rpy_WC_deg"], f"{where}.rpy_WC_deg", 3))
        return RotationMatrix(RollPitchYaw(rpy)).matrix()
    rows = c["R_WC"]
    if not isinstance(rows, list) or len(rows) != 3:
        raise fail(f"{where}.R_WC", f"must be 3 rows of 3 numbers, got {rows!r}",
                    "fix the value")
    R = np.array([numbers(row, f"{where}.R_WC[{i}]", 3) for i, row in enumerate(rows)])
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise fail(f"{where}.R_WC", "is not a rotation matrix (orthonormal to 1e-6, det +1)",
                    "copy all digits of the calibration, or give rpy_WC_deg instead")
    return R


def read_camera_file(path: str | Path) -> list[CameraEntry]:
    """The checked cameras of a camera file (module docstring), in file order."""
    path = Path(path)
    if not path.is_file():
        raise fail(str(path), "no such camera file",
                    "run `drake-swing calibrate --images DIR --output FILE` first")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise fail(str(path), f"not valid YAML ({e})", "fix the syntax") from e
    top = mapping(raw, str(path), {"cameras"}, set())
    if not isinstance(top["cameras"], list) or not top["cameras"]:
        raise fail(f"{path}: cameras", "must be a non-empty list", "list the cameras")
    entries, names = [], set()
    for index, node in enumerate(top["cameras"]):
        where = f"{path}: cameras[{index}]"
        c = mapping(node, where, {"name", "width", "height", "focal_px", "principal_point_px",
                                   "p_WC"}, {"R_WC", "rpy_WC_deg", "distortion", "diagnostics"})
        name = unique_name(c["name"], f"{where}.name", names)
        width = integer(c["width"], f"{where}.width", 16)
        height = integer(c["height"], f"{where}.height", 16)
        fx, fy = numbers(c["focal_px"], f"{where}.focal_px", 2)
        cx, cy = numbers(c["principal_point_px"], f"{where}.principal_point_px", 2)
        if not (fx > 0 and fy > 0):
            raise fail(f"{where}.focal_px", f"must be > 0, got {[fx, fy]}", "fix the value")
        if not (0 <= cx < width and 0 <= cy < height):
            raise fail(f"{where}.principal_point_px", f"{[cx, cy]} is outside the {width} x "
                        f"{height} image", "fix it or width/height")
        p_WC = numbers(c["p_WC"], f"{where}.p_WC", 3)
        distortion = (numbers(c["distortion"], f"{where}.distortion", 5)
                      if "distortion" in c else np.zeros(5))
        entries.append(CameraEntry(name, PinholeCamera.from_pose(
            intrinsics(fx, fy, cx, cy), _rotation(c, where), p_WC, width, height), distortion))
    return entries


def load_camera_file(path: str | Path) -> list[PinholeCamera]:
    """The calibrated PinholeCamera models of a camera file, in file order."""
    return [entry.camera for entry in read_camera_file(path)]


def distortion_shift_px(entry: CameraEntry, samples: int = 32) -> float:
    """The largest shift, px, that the lens distortion causes along the image border.

    PinholeCamera has no distortion, so this is the model error the estimator would make at the
    edges of the image.
    """
    cam = entry.camera
    t = np.linspace(0.0, 1.0, samples)
    w, h = cam.width - 1.0, cam.height - 1.0
    border = np.concatenate([np.column_stack([t * w, 0 * t]), np.column_stack([t * w, h + 0 * t]),
                             np.column_stack([0 * t, t * h]), np.column_stack([w + 0 * t, t * h])])
    rays = np.column_stack([border, np.ones(len(border))]) @ np.linalg.inv(cam.K).T
    shifted = project_opencv(rays, np.eye(3)[None], np.zeros((1, 3)), cam.K, entry.distortion)[0]
    return float(np.linalg.norm(shifted - border, axis=1).max())


def cameras_from_file(path: str | Path, scenario: Scenario,
                      max_distortion_px: float = 1.0) -> list[PinholeCamera]:
    """The estimator's calibration for `scenario`: the file's cameras in scenario.cameras order.

    Each scenario camera must be in the file, by name and with the same image size. A lens whose
    distortion moves the image border by more than `max_distortion_px` is refused: the
    estimator's pinhole model cannot represent it.
    """
    entries = {e.name: e for e in read_camera_file(path)}
    cameras = []
    for index, config in enumerate(scenario.cameras):
        entry = entries.get(config.name)
        if entry is None:
            raise fail(str(path), f"has no camera {config.name!r} (scenario cameras[{index}]), "
                        f"only {', '.join(entries)}",
                        "calibrate that camera or rename it to match the scenario")
        cam = entry.camera
        if (cam.width, cam.height) != (config.width, config.height):
            raise fail(f"{path}: {config.name}", f"is {cam.width} x {cam.height} px but the "
                        f"scenario's is {config.width} x {config.height}",
                        "calibrate at the resolution the scenario streams")
        shift = distortion_shift_px(entry)
        if shift > max_distortion_px:
            raise fail(f"{path}: {config.name}.distortion", f"moves the image border by up to "
                        f"{shift:.2f} px, more than the {max_distortion_px} px the estimator's "
                        "distortion-free pinhole tolerates",
                        "use a lens with less distortion or undistort the frames first")
        cameras.append(cam)
    return cameras
