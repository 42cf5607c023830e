"""Camera calibration from chessboard images: intrinsics and the poses of fixed cameras.

Paper 5.1: a chessboard on the robot's end effector, 26 pictures per camera; intrinsics by
OpenCV, the camera poses by Park and Martin's AX = XB method. `run()` (`drake-swing calibrate`)
does both from a directory of images and robot poses and writes a camera file;
`cameras_from_file()` turns that file into the estimator's `PinholeCamera` calibration.

The maths
---------
Camera model (drake_swing.camera, eq. 22-25, plus OpenCV's lens distortion). A board point p_T
(frame T: origin at an inner corner, x along the board's `cols` corners, y along its `rows`,
z into the board) is seen at

    p_C = R_CT p_T + p_CT,   x = (p_Cx / p_Cz, p_Cy / p_Cz),   x_d = distort(x; k1 k2 p1 p2 k3),
    [u, v, 1]^T = K [x_d, 1]^T,   K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]].

Intrinsics (Zhang's method, cv2.calibrateCamera). The board is planar (z_T = 0), so each view i
is a homography H_i ~ K [r1 r2 p_CT]_i. Orthonormal r1, r2 give two linear constraints per view,
h1^T B h2 = 0 and h1^T B h1 = h2^T B h2 on B = K^-T K^-1, hence K in closed form from >= 3
views; a Levenberg-Marquardt bundle over K, the distortion and every view's X_CT_i then
minimises the reprojection error of the corners (cv2.findChessboardCorners + cv2.cornerSubPix).

Camera pose (hand-eye calibration, eye-to-hand). Frames: W world, R robot base, G end effector
(`robot.ee_frame`, tool0 by default), T board, C camera. For image i forward kinematics gives
X_RG_i and Zhang's bundle gives X_CT_i. The board is rigid on G and the camera is fixed in R:

    X_RG_i X_GT = X_RC X_CT_i   for every i;  unknown X_RC (the answer) and X_GT (the mount).

Eliminating X_GT between images i and j gives AX = XB with X = X_RC,

    A = X_GR_j^-1 X_GR_i  (robot motion),   B = X_CT_j X_CT_i^-1  (board motion seen by C).

Park and Martin (1994) solve the rotation part in log coordinates: R_A R_X = R_X R_B means
alpha = R_X beta for alpha = log R_A, beta = log R_B, so R_X = (M^T M)^(-1/2) M^T with
M = sum_k beta_k alpha_k^T; then p_X from the stacked (R_A - I) p_X = R_X p_B - p_A by least
squares. OpenCV's cv2.calibrateHandEye(method=CALIB_HAND_EYE_PARK) implements the eye-in-hand
form X_bg_i X_gc X_ct_i = const (returning X_gc, "cam2gripper"). Passing the inverted gripper
poses X_GR_i = X_RG_i^-1 as its "gripper2base" turns that into X_GR_i X_RC X_CT_i = X_GT = const,
which is our equation, and its answer is X_RC. Then X_GT is the average over i of
X_GR_i X_RC X_CT_i (rotations projected back onto SO(3)) and X_WC = X_WR X_RC.

Check. Posing the board by the chain X_CT_i = X_RC^-1 X_RG_i X_GT instead of by its own view
must reproject onto the detected corners; the RMS (`handeye_rms_px`) exposes images paired with
the wrong pose, joint angles in the wrong unit or order, or a board that slipped on the gripper.

Input directory
---------------
`DIR/calibration.json` (paths in it are relative to DIR):

    {
      "board": {"inner_corners": [9, 6], "square_m": 0.04},
      "robot": {"p_WR": [0.0, -0.10, 0.50], "yaw_WR_deg": 0.0, "ee_frame": "tool0"},
      "cameras": [
        {"name": "camera_left", "width": 1024, "height": 768,
         "views": [{"image": "camera_left/00.png", "q_deg": [130.6, -52.8, -115.8, -11.4, 49.3, 0]},
                   {"image": "camera_left/01.png", "tcp_pose": [x, y, z, rx, ry, rz]}, ...]}
      ],
      "min_images": 10, "skip_undetected": false, "distortion_model": "k1k2p1p2",
      "max_handeye_rms_px": 5.0
    }

- `board.inner_corners`: [cols, rows] inner corners, one odd and one even count, so the board
  looks different when turned by 180 deg. Frame T: origin at the inner corner diagonal to a
  *black* corner square, x along the `cols` corners, y along the `rows` corners, and, seen from
  the printed side, x turns to y clockwise (z points into the board). `square_m`: square side.
- `robot`: the robot base pose in W as in the scenario (`robot.p_WR`, `robot.yaw_WR_deg`), and
  the frame G of the UR5 model the board is fixed to (`ee_frame`, default tool0). The board's pose
  on G is estimated, not given.
- one of, per view: `q_deg`, the six joint angles (forward kinematics of the project's UR5 URDF),
  or `tcp_pose`, G in R as the UR controller reports it (`actual_TCP_pose`: metres and an axis-angle
  vector in radians, with the controller's TCP offset zero so that G = tool0). On a real robot
  prefer `tcp_pose`: the controller applies the robot's own kinematic calibration.
- optional: `min_images` (usable images needed per camera, >= 3, default 10); `skip_undetected`
  (default false: an image without a detectable board is an error naming the file);
  `distortion_model`: "none", "k1k2p1p2" (default) or "k1k2p1p2k3"; `max_handeye_rms_px`.

Camera file (written by `run`, read by `load_camera_file`), YAML:

    cameras:
    - name: camera_left
      width: 1024
      height: 768
      focal_px: [fx, fy]
      principal_point_px: [cx, cy]
      distortion: [k1, k2, p1, p2, k3]   # OpenCV order; optional, default zeros
      p_WC: [x, y, z]                    # optical centre in W, m
      R_WC: [[...], [...], [...]]        # or rpy_WC_deg: [r, p, y] (Drake RollPitchYaw)
      diagnostics: {...}                 # optional, ignored by the loader

Every problem with the inputs raises ValueError naming the file and field, and how to fix it.
"""

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml
from pydrake.geometry import (
    Box,
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from drake_swing.camera import PinholeCamera, intrinsics
from drake_swing.paths import add_package
from drake_swing.scenario import Scenario
from drake_swing.station import (
    BACKGROUND_RGB,
    RENDERER,
    UR5_BASE,
    UR5_URL,
    camera_model,
    robot_base_pose,
)

MANIFEST_NAME = "calibration.json"
DEFAULT_EE_FRAME = "tool0"
DEFAULT_MIN_IMAGES = 10
DEFAULT_MAX_HANDEYE_RMS_PX = 5.0
DISTORTION_MODELS = {
    "none": (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3),
    "k1k2p1p2": cv2.CALIB_FIX_K3,
    "k1k2p1p2k3": 0,
}
DEFAULT_DISTORTION_MODEL = "k1k2p1p2"


@dataclass(frozen=True)
class Chessboard:
    """A planar chessboard: `cols` x `rows` inner corners `square_m` apart (frame T above)."""

    cols: int
    rows: int
    square_m: float

    def points_T(self) -> np.ndarray:
        """Inner corners in T, (rows * cols, 3), row by row (OpenCV's order)."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * self.square_m


@dataclass(frozen=True)
class View:
    image: Path
    X_RG: RigidTransform  # the end effector in the robot base when the image was taken


@dataclass(frozen=True)
class CameraViews:
    name: str
    width: int
    height: int
    views: list[View]


@dataclass(frozen=True)
class Manifest:
    path: Path
    board: Chessboard
    X_WR: RigidTransform
    ee_frame: str
    cameras: list[CameraViews]
    min_images: int
    skip_undetected: bool
    distortion_model: str
    max_handeye_rms_px: float


@dataclass
class CameraCalibration:
    """One camera's result: intrinsics, pose, the board's mount on G, and the fit quality."""

    name: str
    width: int
    height: int
    K: np.ndarray
    distortion: np.ndarray  # k1, k2, p1, p2, k3
    X_RC: RigidTransform
    X_WC: RigidTransform
    X_GT: RigidTransform
    rms_px: float  # Zhang's bundle, every view posed freely
    handeye_rms_px: float  # every view posed by the chain X_RC^-1 X_RG_i X_GT
    images_used: list[str] = field(default_factory=list)
    images_skipped: list[str] = field(default_factory=list)

    def pinhole(self) -> PinholeCamera:
        return PinholeCamera.from_pose(self.K, self.X_WC.rotation().matrix(),
                                       self.X_WC.translation(), self.width, self.height)


# ---------------------------------------------------------------------------------------------
# Manifest


def _fail(where: str, problem: str, fix: str) -> ValueError:
    return ValueError(f"{where}: {problem}; {fix}")


def _mapping(node: object, where: str, required: set[str], optional: set[str]) -> dict:
    if not isinstance(node, dict):
        raise _fail(where, f"must be a mapping, got {node!r}", "see drake_swing.calibration")
    missing = sorted(required - node.keys())
    if missing:
        raise _fail(where, f"is missing {', '.join(missing)}",
                    f"it takes {', '.join(sorted(required | optional))}")
    unknown = sorted(node.keys() - required - optional)
    if unknown:
        raise _fail(f"{where}.{unknown[0]}", "is unknown",
                    f"{where} takes {', '.join(sorted(required | optional))}")
    return node


def _numbers(node: object, where: str, n: int) -> np.ndarray:
    ok = (isinstance(node, list) and len(node) == n
          and all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                  for v in node))
    if not ok:
        raise _fail(where, f"must be a list of {n} finite numbers, got {node!r}",
                    "fix the value")
    return np.array(node, float)


def _integer(node: object, where: str, lo: int) -> int:
    if isinstance(node, bool) or not isinstance(node, int) or node < lo:
        raise _fail(where, f"must be an integer >= {lo}, got {node!r}", "fix the value")
    return node


def _positive(node: object, where: str) -> float:
    if isinstance(node, bool) or not isinstance(node, int | float) or not node > 0:
        raise _fail(where, f"must be a number > 0, got {node!r}", "fix the value")
    return float(node)


def _tcp_pose_to_transform(pose: np.ndarray) -> RigidTransform:
    """UR's [x, y, z, rx, ry, rz] (axis-angle vector) as a RigidTransform."""
    R, _ = cv2.Rodrigues(np.asarray(pose[3:], float))
    return RigidTransform(RotationMatrix(R), pose[:3])


class _Kinematics:
    """Forward kinematics X_RG(q) of the project's UR5 model (base_link = R)."""

    def __init__(self, ee_frame: str, where: str) -> None:
        self._plant = MultibodyPlant(0.0)
        parser = Parser(self._plant)
        add_package(parser.package_map())
        robot = parser.AddModels(url=UR5_URL)[0]
        self._plant.WeldFrames(self._plant.world_frame(),
                               self._plant.GetFrameByName(UR5_BASE, robot))
        if not self._plant.HasFrameNamed(ee_frame, robot):
            raise _fail(where, f"the UR5 model {UR5_URL} has no frame {ee_frame!r}",
                        f"use e.g. {DEFAULT_EE_FRAME!r} or 'cylinder_mouth'")
        self._plant.Finalize()
        self._ee = self._plant.GetFrameByName(ee_frame, robot)
        self._context = self._plant.CreateDefaultContext()

    def X_RG(self, q: np.ndarray) -> RigidTransform:
        self._plant.SetPositions(self._context, q)
        return self._ee.CalcPoseInWorld(self._context)


def load_manifest(directory: str | Path) -> Manifest:
    """Reads and checks `directory/calibration.json` (module docstring); poses become X_RG."""
    directory = Path(directory)
    path = directory / MANIFEST_NAME
    if not directory.is_dir():
        raise _fail(str(directory), "is not a directory",
                    f"pass the directory holding {MANIFEST_NAME} and the images")
    if not path.is_file():
        raise _fail(str(path), "no such file",
                    "write the manifest described in drake_swing.calibration")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise _fail(str(path), f"not valid JSON ({e})", "fix the syntax") from e
    top = _mapping(raw, str(path), {"board", "robot", "cameras"},
                   {"min_images", "skip_undetected", "distortion_model", "max_handeye_rms_px"})
    w = f"{path}: board"
    b = _mapping(top["board"], w, {"inner_corners", "square_m"}, set())
    corners = b["inner_corners"]
    if not (isinstance(corners, list) and len(corners) == 2):
        raise _fail(f"{w}.inner_corners", f"must be [cols, rows], got {corners!r}",
                    "count the inner corners along each side")
    cols = _integer(corners[0], f"{w}.inner_corners[0]", 3)
    rows = _integer(corners[1], f"{w}.inner_corners[1]", 3)
    if (cols + rows) % 2 == 0:
        raise _fail(f"{w}.inner_corners", f"{[cols, rows]} looks the same turned by 180 deg",
                    "use a board with one odd and one even count of inner corners, e.g. [9, 6]")
    board = Chessboard(cols, rows, _positive(b["square_m"], f"{w}.square_m"))

    w = f"{path}: robot"
    r = _mapping(top["robot"], w, {"p_WR", "yaw_WR_deg"}, {"ee_frame"})
    X_WR = RigidTransform(RotationMatrix.MakeZRotation(np.radians(
        _numbers([r["yaw_WR_deg"]], f"{w}.yaw_WR_deg", 1)[0])), _numbers(r["p_WR"], f"{w}.p_WR", 3))
    ee_frame = r.get("ee_frame", DEFAULT_EE_FRAME)
    if not isinstance(ee_frame, str):
        raise _fail(f"{w}.ee_frame", f"must be a frame name, got {ee_frame!r}", "fix the value")

    min_images = _integer(top.get("min_images", DEFAULT_MIN_IMAGES), f"{path}: min_images", 3)
    skip = top.get("skip_undetected", False)
    if not isinstance(skip, bool):
        raise _fail(f"{path}: skip_undetected", f"must be true or false, got {skip!r}",
                    "fix the value")
    model = top.get("distortion_model", DEFAULT_DISTORTION_MODEL)
    if model not in DISTORTION_MODELS:
        raise _fail(f"{path}: distortion_model", f"{model!r} is unknown",
                    f"use one of {', '.join(DISTORTION_MODELS)}")
    max_rms = _positive(top.get("max_handeye_rms_px", DEFAULT_MAX_HANDEYE_RMS_PX),
                        f"{path}: max_handeye_rms_px")

    if not isinstance(top["cameras"], list) or not top["cameras"]:
        raise _fail(f"{path}: cameras", "must be a non-empty list", "list the cameras")
    kinematics: _Kinematics | None = None
    cameras, names = [], set()
    for c_index, node in enumerate(top["cameras"]):
        w = f"{path}: cameras[{c_index}]"
        c = _mapping(node, w, {"name", "width", "height", "views"}, set())
        name = c["name"]
        if not isinstance(name, str) or not name or name in names:
            raise _fail(f"{w}.name", f"{name!r} is empty, not a string or repeated",
                        "give every camera a unique name (the scenario's camera name)")
        names.add(name)
        width = _integer(c["width"], f"{w}.width", 16)
        height = _integer(c["height"], f"{w}.height", 16)
        if not isinstance(c["views"], list):
            raise _fail(f"{w}.views", "must be a list", "list one entry per image")
        views = []
        for v_index, view_node in enumerate(c["views"]):
            wv = f"{w}.views[{v_index}]"
            v = _mapping(view_node, wv, {"image"}, {"q_deg", "tcp_pose"})
            if ("q_deg" in v) == ("tcp_pose" in v):
                raise _fail(wv, "needs exactly one of q_deg and tcp_pose",
                            "give the robot pose of this image once")
            if not isinstance(v["image"], str):
                raise _fail(f"{wv}.image", f"must be a file name, got {v['image']!r}",
                            "fix the value")
            image = directory / v["image"]
            if not image.is_file():
                raise _fail(f"{wv}.image", f"{image}: no such file",
                            "copy the image there or fix its name in the manifest")
            if "q_deg" in v:
                if kinematics is None:
                    kinematics = _Kinematics(ee_frame, f"{path}: robot.ee_frame")
                X_RG = kinematics.X_RG(np.radians(_numbers(v["q_deg"], f"{wv}.q_deg", 6)))
            else:
                X_RG = _tcp_pose_to_transform(_numbers(v["tcp_pose"], f"{wv}.tcp_pose", 6))
            views.append(View(image, X_RG))
        if len(views) < min_images:
            raise _fail(f"{w}.views", f"{name} has {len(views)} images, fewer than min_images "
                        f"= {min_images}", "take more pictures of the board in varied poses")
        cameras.append(CameraViews(name, width, height, views))
    return Manifest(path, board, X_WR, ee_frame, cameras, min_images, skip, model, max_rms)


# ---------------------------------------------------------------------------------------------
# Corners


def _patch_mean(grey: np.ndarray, uv: np.ndarray, half: int = 2) -> float | None:
    u, v = int(round(uv[0])), int(round(uv[1]))
    if not (half <= u < grey.shape[1] - half and half <= v < grey.shape[0] - half):
        return None
    return float(grey[v - half:v + half + 1, u - half:u + half + 1].mean())


def _canonical_order(grid: np.ndarray, grey: np.ndarray) -> np.ndarray | None:
    """The detected corners (rows, cols, 2) reordered to the board frame T, or None.

    OpenCV may start its corner order at any of the four outer corners (its result does not say
    which way round the board is). Of the four orderings, T's is the one with a right-handed grid
    in the image (x turns to y clockwise: the printed side faces the camera) and a black square
    diagonal to the origin; with one odd and one even count exactly one ordering passes.
    """
    for candidate in (grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]):
        o = candidate[0, 0]
        dx, dy = candidate[0, 1] - o, candidate[1, 0] - o
        if dx[0] * dy[1] - dx[1] * dy[0] <= 0:
            continue
        outer = _patch_mean(grey, o - 0.5 * dx - 0.5 * dy)  # square diagonal to the origin
        beside = _patch_mean(grey, o + 0.5 * dx - 0.5 * dy)  # its neighbour, the other colour
        if outer is not None and beside is not None and outer + 20.0 < beside:
            return candidate
    return None


def read_grey(path: Path) -> np.ndarray:
    grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise _fail(str(path), "cannot be read as an image", "replace it with a PNG or JPEG")
    return grey


def find_corners(grey: np.ndarray, board: Chessboard) -> np.ndarray | None:
    """Sub-pixel inner corners (rows * cols, 2) in T's order, or None if the board is not seen."""
    found, corners = cv2.findChessboardCorners(
        grey, (board.cols, board.rows),
        flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not found:
        return None
    grid = corners.reshape(board.rows, board.cols, 2)
    # The refinement window must stay inside one square: a third of the corner spacing.
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())
    half = int(np.clip(0.35 * spacing, 2, 15))
    refined = cv2.cornerSubPix(
        grey, corners, (half, half), (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))
    ordered = _canonical_order(refined.reshape(board.rows, board.cols, 2), grey)
    return None if ordered is None else ordered.reshape(-1, 2)


# ---------------------------------------------------------------------------------------------
# Calibration


def _transform(R: np.ndarray, p: np.ndarray) -> RigidTransform:
    return RigidTransform(RotationMatrix(np.asarray(R, float)), np.asarray(p, float).ravel())


def _project_to_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def _reprojection_rms(points_T: np.ndarray, uv: np.ndarray, X_CT: RigidTransform, K: np.ndarray,
                      distortion: np.ndarray) -> float:
    rvec, _ = cv2.Rodrigues(X_CT.rotation().matrix())
    projected, _ = cv2.projectPoints(points_T, rvec, X_CT.translation(), K, distortion)
    return float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - uv) ** 2, axis=1))))


def calibrate_camera(camera: CameraViews, manifest: Manifest) -> CameraCalibration:
    """Zhang's intrinsics, then Park-Martin eye-to-hand X_RC, for one fixed camera."""
    board = manifest.board
    used, skipped, image_points, X_RG = [], [], [], []
    for view in camera.views:
        grey = read_grey(view.image)
        if grey.shape != (camera.height, camera.width):
            raise _fail(str(view.image), f"is {grey.shape[1]} x {grey.shape[0]} px but camera "
                        f"{camera.name} is {camera.width} x {camera.height}",
                        "fix the camera's width/height or the image in the manifest")
        corners = find_corners(grey, board)
        if corners is None:
            if not manifest.skip_undetected:
                raise _fail(str(view.image), f"no {board.cols} x {board.rows} chessboard found "
                            "(or its orientation is ambiguous)",
                            "retake it with the whole board and its white border in view, remove "
                            "it from the manifest, or set skip_undetected: true")
            skipped.append(view.image.name)
            continue
        used.append(view.image.name)
        image_points.append(corners.astype(np.float32))
        X_RG.append(view.X_RG)
    if len(used) < manifest.min_images:
        raise _fail(f"{manifest.path}: cameras[{camera.name}]",
                    f"only {len(used)} usable images, min_images = {manifest.min_images} "
                    f"(no board in: {', '.join(skipped)})",
                    "take more pictures with the whole board in view")

    points_T = board.points_T().astype(np.float32)
    rms, K, distortion, rvecs, tvecs = cv2.calibrateCamera(
        [points_T] * len(used), image_points, (camera.width, camera.height), None, None,
        flags=DISTORTION_MODELS[manifest.distortion_model],
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12))
    distortion = np.asarray(distortion, float).ravel()[:5]
    X_CT = [_transform(cv2.Rodrigues(r)[0], t) for r, t in zip(rvecs, tvecs, strict=True)]

    # Eye-to-hand: OpenCV's "gripper2base" slot takes X_GR_i (module docstring).
    X_GR = [X.inverse() for X in X_RG]
    R_RC, p_RC = cv2.calibrateHandEye(
        [X.rotation().matrix() for X in X_GR], [X.translation() for X in X_GR],
        [X.rotation().matrix() for X in X_CT], [X.translation() for X in X_CT],
        method=cv2.CALIB_HAND_EYE_PARK)
    X_RC = _transform(R_RC, p_RC)
    mounts = [X_GR[i] @ X_RC @ X_CT[i] for i in range(len(used))]
    X_GT = _transform(_project_to_so3(sum(X.rotation().matrix() for X in mounts)),
                      np.mean([X.translation() for X in mounts], axis=0))

    X_CR = X_RC.inverse()
    chain = np.array([_reprojection_rms(points_T, image_points[i], X_CR @ X_RG[i] @ X_GT, K,
                                        distortion) for i in range(len(used))])
    handeye_rms = float(np.sqrt(np.mean(chain ** 2)))
    if handeye_rms > manifest.max_handeye_rms_px:
        worst = np.argsort(chain)[::-1][:3]
        raise _fail(f"{manifest.path}: cameras[{camera.name}]",
                    f"the robot poses do not explain the images: posing the board by forward "
                    f"kinematics reprojects with RMS {handeye_rms:.1f} px > max_handeye_rms_px "
                    f"= {manifest.max_handeye_rms_px} (worst: "
                    + ", ".join(f"{used[i]} {chain[i]:.1f} px" for i in worst) + ")",
                    "check that each image has its own pose, the joint order and units "
                    "(q_deg is degrees, tcp_pose metres and radians), robot.ee_frame, and that "
                    "the board did not move on the gripper")
    return CameraCalibration(camera.name, camera.width, camera.height, K, distortion, X_RC,
                             manifest.X_WR @ X_RC, X_GT, float(rms), handeye_rms, used, skipped)


def calibrate(directory: str | Path) -> list[CameraCalibration]:
    """Calibrates every camera of `directory/calibration.json`."""
    manifest = load_manifest(directory)
    return [calibrate_camera(camera, manifest) for camera in manifest.cameras]


# ---------------------------------------------------------------------------------------------
# Camera file


def _floats(values: np.ndarray) -> list:
    return np.asarray(values, float).tolist()


def write_camera_file(path: str | Path, calibrations: list[CameraCalibration],
                      source: str = "") -> Path:
    """Writes the camera file (module docstring) with diagnostics per camera."""
    cameras = []
    for c in calibrations:
        cameras.append({
            "name": c.name,
            "width": c.width,
            "height": c.height,
            "focal_px": _floats([c.K[0, 0], c.K[1, 1]]),
            "principal_point_px": _floats([c.K[0, 2], c.K[1, 2]]),
            "distortion": _floats(c.distortion),
            "p_WC": _floats(c.X_WC.translation()),
            "R_WC": _floats(c.X_WC.rotation().matrix()),
            "diagnostics": {
                "rms_reprojection_px": c.rms_px,
                "handeye_rms_px": c.handeye_rms_px,
                "p_RC": _floats(c.X_RC.translation()),
                "R_RC": _floats(c.X_RC.rotation().matrix()),
                "p_GT": _floats(c.X_GT.translation()),  # the board's mount on the end effector
                "R_GT": _floats(c.X_GT.rotation().matrix()),
                "images_used": len(c.images_used),
                "images_skipped": list(c.images_skipped),
            },
        })
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = ("# Camera calibration written by `drake-swing calibrate`"
              + (f" from {source}" if source else "") + ".\n"
              "# Frames: W world, C camera (z forward, x right, y down); distortion in OpenCV's\n"
              "# order [k1, k2, p1, p2, k3]. Read with drake_swing.calibration.load_camera_file.\n")
    path.write_text(header + yaml.safe_dump({"cameras": cameras}, sort_keys=False,
                                            default_flow_style=None, width=100))
    return path


@dataclass(frozen=True)
class CameraEntry:
    name: str
    camera: PinholeCamera
    distortion: np.ndarray


def read_camera_file(path: str | Path) -> list[CameraEntry]:
    """The cameras of a camera file, checked (module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise _fail(str(path), "no such camera file",
                    "run `drake-swing calibrate --images DIR --output FILE` first")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise _fail(str(path), f"not valid YAML ({e})", "fix the syntax") from e
    top = _mapping(raw, str(path), {"cameras"}, set())
    if not isinstance(top["cameras"], list) or not top["cameras"]:
        raise _fail(f"{path}: cameras", "must be a non-empty list", "list the cameras")
    entries, names = [], set()
    for index, node in enumerate(top["cameras"]):
        w = f"{path}: cameras[{index}]"
        c = _mapping(node, w, {"name", "width", "height", "focal_px", "principal_point_px",
                               "p_WC"}, {"R_WC", "rpy_WC_deg", "distortion", "diagnostics"})
        name = c["name"]
        if not isinstance(name, str) or not name or name in names:
            raise _fail(f"{w}.name", f"{name!r} is empty, not a string or repeated",
                        "give every camera a unique name")
        names.add(name)
        width = _integer(c["width"], f"{w}.width", 16)
        height = _integer(c["height"], f"{w}.height", 16)
        fx, fy = _numbers(c["focal_px"], f"{w}.focal_px", 2)
        cx, cy = _numbers(c["principal_point_px"], f"{w}.principal_point_px", 2)
        if not (fx > 0 and fy > 0):
            raise _fail(f"{w}.focal_px", f"must be > 0, got {[fx, fy]}", "fix the value")
        if not (0 <= cx < width and 0 <= cy < height):
            raise _fail(f"{w}.principal_point_px", f"{[cx, cy]} is outside the "
                        f"{width} x {height} image", "fix the value or width/height")
        p_WC = _numbers(c["p_WC"], f"{w}.p_WC", 3)
        if ("R_WC" in c) == ("rpy_WC_deg" in c):
            raise _fail(w, "needs exactly one of R_WC and rpy_WC_deg", "give the orientation once")
        if "R_WC" in c:
            rows = c["R_WC"]
            if not isinstance(rows, list) or len(rows) != 3:
                raise _fail(f"{w}.R_WC", f"must be 3 rows of 3 numbers, got {rows!r}",
                            "fix the value")
            R_WC = np.array([_numbers(row, f"{w}.R_WC[{i}]", 3) for i, row in enumerate(rows)])
            if (np.abs(R_WC.T @ R_WC - np.eye(3)).max() > 1e-6
                    or np.linalg.det(R_WC) < 0):
                raise _fail(f"{w}.R_WC", "is not a rotation matrix (orthonormal, det +1, to 1e-6)",
                            "write all digits of the calibration, or use rpy_WC_deg")
        else:
            R_WC = RotationMatrix(RollPitchYaw(np.radians(
                _numbers(c["rpy_WC_deg"], f"{w}.rpy_WC_deg", 3)))).matrix()
        distortion = np.zeros(5)
        if "distortion" in c:
            distortion = _numbers(c["distortion"], f"{w}.distortion", 5)
        entries.append(CameraEntry(name, PinholeCamera.from_pose(
            intrinsics(fx, fy, cx, cy), R_WC, p_WC, width, height), distortion))
    return entries


def load_camera_file(path: str | Path) -> list[PinholeCamera]:
    """The calibrated PinholeCamera models of a camera file, in file order."""
    return [entry.camera for entry in read_camera_file(path)]


def distortion_shift_px(entry: CameraEntry, samples: int = 32) -> float:
    """Largest image shift the lens distortion causes along the image border, px.

    The estimator projects with the ideal pinhole (PinholeCamera has no distortion), so this is
    the model error it would make at the image edges.
    """
    cam = entry.camera
    t = np.linspace(0.0, 1.0, samples)
    w, h = cam.width - 1, cam.height - 1
    border = np.concatenate([np.column_stack([t * w, np.zeros_like(t)]),
                             np.column_stack([t * w, np.full_like(t, h)]),
                             np.column_stack([np.zeros_like(t), t * h]),
                             np.column_stack([np.full_like(t, w), t * h])])
    rays = np.column_stack([border, np.ones(len(border))]) @ np.linalg.inv(cam.K).T
    distorted, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), cam.K, entry.distortion)
    return float(np.linalg.norm(distorted.reshape(-1, 2) - border, axis=1).max())


def cameras_from_file(path: str | Path, scenario: Scenario,
                      max_distortion_px: float = 1.0) -> list[PinholeCamera]:
    """The estimator's calibration for `scenario`: the file's cameras in scenario.cameras order.

    Each scenario camera must be in the file by name with the same image size. A lens whose
    distortion shifts the image border by more than `max_distortion_px` is refused: the
    estimator's pinhole model cannot represent it.
    """
    entries = {e.name: e for e in read_camera_file(path)}
    cameras = []
    for index, config in enumerate(scenario.cameras):
        entry = entries.get(config.name)
        if entry is None:
            raise _fail(str(path), f"has no camera {config.name!r} (scenario cameras[{index}]); "
                        f"it has {', '.join(entries)}",
                        "calibrate that camera or rename it to match the scenario")
        if (entry.camera.width, entry.camera.height) != (config.width, config.height):
            raise _fail(f"{path}: {config.name}", f"is {entry.camera.width} x "
                        f"{entry.camera.height} px but the scenario's is {config.width} x "
                        f"{config.height}", "calibrate at the resolution the scenario streams")
        shift = distortion_shift_px(entry)
        if shift > max_distortion_px:
            raise _fail(f"{path}: {config.name}.distortion", f"shifts the image border by up to "
                        f"{shift:.2f} px, more than {max_distortion_px} px that the estimator's "
                        "distortion-free pinhole model tolerates",
                        "use a lens with less distortion or undistort the frames first")
        cameras.append(entry.camera)
    return cameras


def run(images: str | Path, output: str | Path) -> list[CameraCalibration]:
    """`drake-swing calibrate`: calibrates from `images` (a manifest directory), writes `output`."""
    calibrations = calibrate(images)
    write_camera_file(output, calibrations, source=f"{Path(images).name}/{MANIFEST_NAME}")
    return calibrations


# ---------------------------------------------------------------------------------------------
# A rendered calibration set (the simulated station's "26 pictures per camera")

RENDER_BOARD = Chessboard(cols=9, rows=6, square_m=0.04)
# The rendered board's mount on tool0: centred on the tool axis 0.16 m out (in front of the
# gripper and cylinder, which end at 0.15 m), its printed side facing along +z_G, so
# R_GT = Rx(pi) (z_T = -z_G points into the board).
BOARD_STANDOFF_M = 0.16


def board_mount(board: Chessboard) -> RigidTransform:
    """X_GT of the rendered board: centred on tool0's axis, facing along +z (see above)."""
    width, height = (board.cols - 1) * board.square_m, (board.rows - 1) * board.square_m
    return RigidTransform(RotationMatrix.MakeXRotation(np.pi),
                          [-width / 2, height / 2, BOARD_STANDOFF_M])


def _add_board(plant: MultibodyPlant, frame, board: Chessboard, X_GT: RigidTransform) -> None:
    """Squares and a one-square white border as coplanar boxes, the printed face at z_T = 0."""
    s, depth = board.square_m, 0.004
    X_BT = frame.GetFixedPoseInBodyFrame() @ X_GT
    black, white = np.array([0.03, 0.03, 0.03, 1.0]), np.array([0.95, 0.95, 0.95, 1.0])
    for a in range(board.cols + 1):
        for b in range(board.rows + 1):
            # Square (a, b) spans x in [(a-1)s, a s], y in [(b-1)s, b s]; (0, 0) is black.
            centre = [(a - 0.5) * s, (b - 0.5) * s, depth / 2]
            plant.RegisterVisualGeometry(frame.body(), X_BT @ RigidTransform(centre),
                                         Box(s, s, depth), f"board_{a}_{b}",
                                         black if (a + b) % 2 == 0 else white)
    x0, x1 = -2 * s, (board.cols + 1) * s  # the border's outer edges
    y0, y1 = -2 * s, (board.rows + 1) * s
    strips = [((x0 + x1) / 2, y0 + s / 2, x1 - x0, s), ((x0 + x1) / 2, y1 - s / 2, x1 - x0, s),
              (x0 + s / 2, (y0 + y1) / 2, s, y1 - y0 - 2 * s),
              (x1 - s / 2, (y0 + y1) / 2, s, y1 - y0 - 2 * s)]
    for k, (cx, cy, sx, sy) in enumerate(strips):
        plant.RegisterVisualGeometry(frame.body(), X_BT @ RigidTransform([cx, cy, depth / 2]),
                                     Box(sx, sy, depth), f"board_border_{k}", white)


def _board_outline_T(board: Chessboard) -> np.ndarray:
    s = board.square_m
    x0, x1, y0, y1 = -2 * s, (board.cols + 1) * s, -2 * s, (board.rows + 1) * s
    return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])


def _board_target(rng: np.random.Generator, cam: PinholeCamera, board: Chessboard
                  ) -> RigidTransform:
    """A random board pose X_WT 1.2-1.7 m in front of `cam`, tilted 20-40 deg from facing it."""
    R_WC, p_WC = cam.X_WC
    K = cam.K
    u = K[0, 2] + rng.uniform(-0.28, 0.28) * cam.width
    v = K[1, 2] + rng.uniform(-0.22, 0.22) * cam.height
    ray_C = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
    depth = rng.uniform(1.2, 1.7)
    centre_W = p_WC + R_WC @ (depth * ray_C)
    z = R_WC @ (ray_C / np.linalg.norm(ray_C))  # facing the camera: z_T along the ray
    x = R_WC[:, 0] - (R_WC[:, 0] @ z) * z
    x /= np.linalg.norm(x)
    R_facing = np.column_stack([x, np.cross(z, x), z])
    phi = rng.uniform(0.0, 2 * np.pi)
    axis = np.cos(phi) * x + np.sin(phi) * np.cross(z, x)
    tilt = RotationMatrix(_axis_angle(axis, np.radians(rng.uniform(20.0, 40.0))))
    R_WT = tilt @ RotationMatrix(R_facing) @ RotationMatrix.MakeZRotation(
        np.radians(rng.uniform(-40.0, 40.0)))
    centre_T = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    return RigidTransform(R_WT, centre_W - R_WT @ centre_T)


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    from pydrake.common.eigen_geometry import AngleAxis

    return AngleAxis(angle, axis / np.linalg.norm(axis)).rotation()


def render_calibration_set(scenario: Scenario, directory: str | Path, views_per_camera: int = 26,
                           board: Chessboard = RENDER_BOARD, seed: int = 0,
                           noise_std: float = 2.0, max_attempts: int = 400) -> Path:
    """Renders `views_per_camera` chessboard images per scenario camera and writes a manifest.

    The scene is the UR5 on its scenario base pose with the board `board_mount(board)` on tool0,
    seen by each scenario camera (RgbdSensor + RenderEngineVtk, the ideal pinhole of
    `camera_model`). Board poses are drawn in front of each camera (`_board_target`), solved by
    inverse kinematics near the home posture, and kept when the whole board is in the image and
    detectable. Images get Gaussian noise of `noise_std` grey levels. Returns the manifest path.
    """
    directory = Path(directory)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    add_package(parser.package_map())
    robot = parser.AddModels(url=UR5_URL)[0]
    X_WR = robot_base_pose(scenario)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(UR5_BASE, robot), X_WR)
    ee = plant.GetFrameByName(DEFAULT_EE_FRAME, robot)
    X_GT = board_mount(board)
    _add_board(plant, ee, board, X_GT)
    plant.Finalize()
    params = RenderEngineVtkParams()
    params.default_clear_color = list(BACKGROUND_RGB)
    scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(params))
    sensors, models = {}, {}
    for config in scenario.cameras:
        cam = camera_model(config)
        R_WC, p_WC = cam.X_WC
        core = RenderCameraCore(RENDERER, CameraInfo(config.width, config.height,
                                                     *config.focal_px, *config.principal_point_px),
                                ClippingRange(0.05, 20.0), RigidTransform())
        sensor = builder.AddNamedSystem(config.name, RgbdSensor(
            scene_graph.world_frame_id(), _transform(R_WC, p_WC), ColorRenderCamera(core, False),
            DepthRenderCamera(core, DepthRange(0.06, 19.0))))
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        sensors[config.name], models[config.name] = sensor, cam
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q_home = np.radians(scenario.robot.home_q_deg)
    rng = np.random.default_rng(seed)
    outline_T = _board_outline_T(board)

    cameras = []
    for config in scenario.cameras:
        cam, sensor = models[config.name], sensors[config.name]
        (directory / config.name).mkdir(parents=True, exist_ok=True)
        views = []
        for _ in range(max_attempts):
            if len(views) == views_per_camera:
                break
            X_WG = _board_target(rng, cam, board) @ X_GT.inverse()
            ik = InverseKinematics(plant)
            ik.AddPositionConstraint(ee, np.zeros(3), plant.world_frame(),
                                     X_WG.translation() - 1e-3, X_WG.translation() + 1e-3)
            ik.AddOrientationConstraint(plant.world_frame(), X_WG.rotation(), ee,
                                        RotationMatrix(), 1e-3)
            prog = ik.get_mutable_prog()
            prog.AddQuadraticErrorCost(np.eye(6), q_home, ik.q())
            prog.SetInitialGuess(ik.q(), q_home)
            result = Solve(prog)
            if not result.is_success():
                continue
            q = result.GetSolution(ik.q())
            plant.SetPositions(plant_context, q)
            X_WT = ee.CalcPoseInWorld(plant_context) @ X_GT
            uv = cam.project(outline_T @ X_WT.rotation().matrix().T + X_WT.translation())
            margin = 4.0
            if (uv.min() < margin or uv[:, 0].max() > cam.width - 1 - margin
                    or uv[:, 1].max() > cam.height - 1 - margin):
                continue
            rgba = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(context))
            grey = cv2.cvtColor(np.ascontiguousarray(rgba.data), cv2.COLOR_RGBA2GRAY)
            if noise_std > 0:
                noise = rng.normal(0.0, noise_std, grey.shape)
                grey = np.clip(np.round(grey + noise), 0, 255).astype(np.uint8)
            if find_corners(grey, board) is None:  # e.g. the arm in front of the board
                continue
            name = f"{config.name}/{len(views):02d}.png"
            cv2.imwrite(str(directory / name), grey)
            views.append({"image": name, "q_deg": np.degrees(q).tolist()})
        if len(views) < views_per_camera:
            raise RuntimeError(f"render_calibration_set: only {len(views)} usable board poses "
                               f"for {config.name} in {max_attempts} attempts")
        cameras.append({"name": config.name, "width": config.width, "height": config.height,
                        "views": views})
    manifest = {
        "board": {"inner_corners": [board.cols, board.rows], "square_m": board.square_m},
        "robot": {"p_WR": list(scenario.robot.p_WR), "yaw_WR_deg": scenario.robot.yaw_WR_deg,
                  "ee_frame": DEFAULT_EE_FRAME},
        "cameras": cameras,
    }
    path = directory / MANIFEST_NAME
    path.write_text(json.dumps(manifest, indent=1))
    return path
