"""Camera calibration from chessboard images: intrinsics and the poses of fixed cameras.

Paper 5.1: a chessboard on the robot's end effector, 26 pictures per camera, intrinsics by
OpenCV, camera poses by Park and Martin's AX = XB method. `run()` (`drake-swing calibrate`) does
both from a directory of images and robot poses and writes a camera file; `cameras_from_file()`
turns that file into the `PinholeCamera` calibration the estimator takes.

The maths
---------
Camera model: the pinhole of drake_swing.camera (eq. 22-25) plus OpenCV's lens distortion. A
board point p_T (frame T: origin at an inner corner, x along the board's `cols` corners, y along
its `rows`, z into the board) is imaged at

    p_C = R_CT p_T + p_CT,  x = (p_Cx, p_Cy) / p_Cz,  x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6)
          + tangential(p1, p2),  [u, v]^T = (fx x_d + cx, fy y_d + cy),  r = |x|.

1. Intrinsics, Zhang's method (cv2.calibrateCamera). The board is planar (z_T = 0), so view i
   is a homography H_i ~ K [r1 r2 p_CT]_i. Orthonormal r1, r2 give two linear constraints per
   view, h1^T B h2 = 0 and h1^T B h1 = h2^T B h2 on B = K^-T K^-1, hence K in closed form from
   >= 3 views; Levenberg-Marquardt over K, the distortion and every view's X_CT_i then minimises
   the corners' reprojection error (corners: cv2.findChessboardCorners + cv2.cornerSubPix).

2. Camera pose, hand-eye calibration in the eye-to-hand configuration. Frames: W world, R robot
   base, G end effector (`robot.ee_frame`, tool0 by default), T board, C camera. For image i
   forward kinematics gives X_RG_i and step 1 gives X_CT_i. The board is rigid on G and the
   camera fixed in R, so

       X_RG_i X_GT = X_RC X_CT_i  for every i;  unknowns X_RC (the answer) and X_GT (the mount).

   Eliminating X_GT between images i and j gives AX = XB with X = X_RC,
   A = X_GR_j^-1 X_GR_i (the robot's motion) and B = X_CT_j X_CT_i^-1 (the board's, seen by C).
   Park and Martin (1994) solve the rotation in log coordinates: R_A R_X = R_X R_B means
   alpha = R_X beta for alpha = log R_A, beta = log R_B, so R_X = (M^T M)^(-1/2) M^T with
   M = sum_k beta_k alpha_k^T; then p_X from the stacked (R_A - I) p_X = R_X p_B - p_A by least
   squares. cv2.calibrateHandEye(method=CALIB_HAND_EYE_PARK) is written for the eye-in-hand
   case X_bg_i X_gc X_ct_i = const and returns X_gc ("cam2gripper"). Passing the *inverted*
   gripper poses X_GR_i = X_RG_i^-1 in its "gripper2base" slot makes that
   X_GR_i X_RC X_CT_i = X_GT = const, our equation, and its answer X_RC. X_GT is then the mean
   of X_GR_i X_RC X_CT_i (rotations projected back onto SO(3)) and X_WC = X_WR X_RC.

3. Check and refinement. Posing the board by the chain X_CT_i = X_RC^-1 X_RG_i X_GT instead of by
   its own view must still reproject onto the detected corners; a large RMS (`handeye_rms_px`)
   means images paired with the wrong poses, joint angles in the wrong unit or order, or a board
   that slipped. Steps 1-2 pose every view freely (6 parameters per image), so the intrinsics
   absorb the views' noise: on the rendered test set (26 views of a 0.4 m board at 1.2-1.7 m)
   Zhang's fx is 0.4 % off, which puts one camera 6 mm too far back along its axis. With
   `refine` (default) Levenberg-Marquardt then minimises the same reprojection error over the
   chain itself: K, distortion, X_RC and X_GT, 4 + 2 + 12 parameters for all images together,
   starting from steps 1-2. The robot's known metric motion then fixes the scale (sub-millimetre
   on that set); the inverse normal matrix gives the pose's standard deviation.

Input directory
---------------
`DIR/calibration.json` (image paths relative to DIR):

    {"board": {"inner_corners": [9, 6], "square_m": 0.04},
     "robot": {"p_WR": [0.0, -0.10, 0.50], "yaw_WR_deg": 0.0, "ee_frame": "tool0"},
     "cameras": [
       {"name": "camera_left", "width": 1024, "height": 768,
        "views": [{"image": "camera_left/00.png", "q_deg": [130.6, -52.8, -115.8, -11.4, 49.3, 0]},
                  {"image": "camera_left/01.png", "tcp_pose": [x, y, z, rx, ry, rz]}, ...]}]}

- `board.inner_corners` [cols, rows]: one odd and one even count, so that the board looks
  different turned by 180 deg. T's origin is the inner corner diagonal to a *black* corner
  square, chosen so that, seen from the printed side, x (along `cols`) turns clockwise into y
  (along `rows`). `square_m`: the side of a square.
- `robot`: the base pose in W as the scenario gives it (`robot.p_WR`, `robot.yaw_WR_deg`) and
  the frame G of the UR5 model that holds the board (`ee_frame`). The board's pose on G is
  estimated, not given.
- per view, one of `q_deg`: the six joint angles, through the forward kinematics of the
  project's UR5 URDF; or `tcp_pose`: G in R as the UR controller reports it (`actual_TCP_pose`,
  metres and an axis-angle vector in radians, TCP offset zero so that G = tool0). On a real
  robot prefer `tcp_pose`: it includes the robot's own kinematic calibration.
- optional: `min_images` (usable images per camera, >= 3, default 10); `skip_undetected`
  (default false: an image without a board, or with corners reprojecting worse than
  `max_view_rms_px` (default 1.0), is an error naming the file; true skips it); `distortion_model`
  "none", "k1k2" (default), "k1k2p1p2" or "k1k2p1p2k3" (tangential terms trade off against the
  principal point and cost accuracy when the lens has none); `max_handeye_rms_px` (default 5.0);
  `refine` (default true).

Camera file
-----------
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

Every problem with the inputs raises ValueError naming the file and field and the fix.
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
    MakeRenderEngineVtk,
    RenderEngineVtkParams,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder

from drake_swing.camera import PinholeCamera, intrinsics
from drake_swing.paths import add_package
from drake_swing.scenario import Scenario
from drake_swing.station import (
    BACKGROUND_RGB,
    RENDERER,
    UR5_BASE,
    UR5_URL,
    add_camera,
    camera_model,
    robot_base_pose,
)

MANIFEST_NAME = "calibration.json"
DEFAULT_EE_FRAME = "tool0"
DEFAULT_MIN_IMAGES = 10
DEFAULT_MAX_VIEW_RMS_PX = 1.0
DEFAULT_MAX_HANDEYE_RMS_PX = 5.0
# cv2.calibrateCamera flags and the indices into [k1, k2, p1, p2, k3] each model estimates.
DISTORTION_MODELS = {
    "none": (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2
             | cv2.CALIB_FIX_K3, []),
    "k1k2": (cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3, [0, 1]),
    "k1k2p1p2": (cv2.CALIB_FIX_K3, [0, 1, 2, 3]),
    "k1k2p1p2k3": (0, [0, 1, 2, 3, 4]),
}
DEFAULT_DISTORTION_MODEL = "k1k2"


@dataclass(frozen=True)
class Chessboard:
    """A planar chessboard of `cols` x `rows` inner corners `square_m` apart (frame T above)."""

    cols: int
    rows: int
    square_m: float

    def points_T(self) -> np.ndarray:
        """The inner corners in T, (rows * cols, 3), row by row (OpenCV's order)."""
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
    """A checked `calibration.json` (module docstring), robot poses resolved to X_RG."""

    path: Path
    board: Chessboard
    X_WR: RigidTransform
    cameras: list[CameraViews]
    min_images: int = DEFAULT_MIN_IMAGES
    skip_undetected: bool = False
    distortion_model: str = DEFAULT_DISTORTION_MODEL
    max_view_rms_px: float = DEFAULT_MAX_VIEW_RMS_PX
    max_handeye_rms_px: float = DEFAULT_MAX_HANDEYE_RMS_PX
    refine: bool = True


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


# ---------------------------------------------------------------------------------------------
# The manifest


def _fail(where: str, problem: str, fix: str) -> ValueError:
    return ValueError(f"{where}: {problem}; {fix}")


def _mapping(node: object, where: str, required: set[str], optional: set[str]) -> dict:
    takes = ", ".join(sorted(required | optional))
    if not isinstance(node, dict):
        raise _fail(where, f"must be a mapping, got {node!r}", f"give a mapping of {takes}")
    missing = sorted(required - node.keys())
    if missing:
        raise _fail(where, f"is missing {', '.join(missing)}", f"it takes {takes}")
    unknown = sorted(node.keys() - required - optional)
    if unknown:
        raise _fail(f"{where}.{unknown[0]}", "is unknown", f"{where} takes {takes}")
    return node


def _numbers(node: object, where: str, n: int) -> np.ndarray:
    if not (isinstance(node, list) and len(node) == n and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in node)):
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


def _flag(node: object, where: str) -> bool:
    if not isinstance(node, bool):
        raise _fail(where, f"must be true or false, got {node!r}", "fix the value")
    return node


def _name(node: object, where: str, taken: set[str]) -> str:
    if not isinstance(node, str) or not node or node in taken:
        raise _fail(where, f"{node!r} is empty, not a string or repeated",
                    "give every camera a unique name (the scenario's camera name)")
    taken.add(node)
    return node


def _transform(R: np.ndarray, p: np.ndarray) -> RigidTransform:
    return RigidTransform(RotationMatrix(np.asarray(R, float)), np.asarray(p, float).ravel())


def _exp(w: np.ndarray) -> np.ndarray:
    """The rotation matrix of an axis-angle vector (UR's rotation vectors, perturbations)."""
    return cv2.Rodrigues(np.asarray(w, float).reshape(3, 1))[0]


class _Kinematics:
    """Forward kinematics X_RG(q) of the project's UR5 model (its base_link is R)."""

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


def _load_board(node: object, where: str) -> Chessboard:
    b = _mapping(node, where, {"inner_corners", "square_m"}, set())
    corners = b["inner_corners"]
    if not (isinstance(corners, list) and len(corners) == 2):
        raise _fail(f"{where}.inner_corners", f"must be [cols, rows], got {corners!r}",
                    "count the inner corners along each side")
    cols = _integer(corners[0], f"{where}.inner_corners[0]", 3)
    rows = _integer(corners[1], f"{where}.inner_corners[1]", 3)
    if (cols + rows) % 2 == 0:
        raise _fail(f"{where}.inner_corners", f"{[cols, rows]} looks the same turned by 180 deg",
                    "use a board with one odd and one even count of inner corners, e.g. [9, 6]")
    return Chessboard(cols, rows, _positive(b["square_m"], f"{where}.square_m"))


def load_manifest(directory: str | Path) -> Manifest:
    """Reads and checks `directory/calibration.json` (module docstring)."""
    directory = Path(directory)
    path = directory / MANIFEST_NAME
    if not directory.is_dir():
        raise _fail(str(directory), "is not a directory",
                    f"pass the directory that holds {MANIFEST_NAME} and the images")
    if not path.is_file():
        raise _fail(str(path), "no such file",
                    "write the manifest described in drake_swing.calibration")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise _fail(str(path), f"not valid JSON ({e})", "fix the syntax") from e
    where = str(path)
    top = _mapping(raw, where, {"board", "robot", "cameras"},
                   {"min_images", "skip_undetected", "distortion_model", "max_view_rms_px",
                    "max_handeye_rms_px", "refine"})
    board = _load_board(top["board"], f"{where}: board")
    r = _mapping(top["robot"], f"{where}: robot", {"p_WR", "yaw_WR_deg"}, {"ee_frame"})
    yaw = _numbers([r["yaw_WR_deg"]], f"{where}: robot.yaw_WR_deg", 1)[0]
    X_WR = RigidTransform(RotationMatrix.MakeZRotation(np.radians(yaw)),
                          _numbers(r["p_WR"], f"{where}: robot.p_WR", 3))
    ee_frame = r.get("ee_frame", DEFAULT_EE_FRAME)
    if not isinstance(ee_frame, str):
        raise _fail(f"{where}: robot.ee_frame", f"must be a frame name, got {ee_frame!r}",
                    "fix the value")
    model = top.get("distortion_model", DEFAULT_DISTORTION_MODEL)
    if model not in DISTORTION_MODELS:
        raise _fail(f"{where}: distortion_model", f"{model!r} is unknown",
                    f"use one of {', '.join(DISTORTION_MODELS)}")
    options = dict(
        min_images=_integer(top.get("min_images", DEFAULT_MIN_IMAGES),
                            f"{where}: min_images", 3),
        skip_undetected=_flag(top.get("skip_undetected", False), f"{where}: skip_undetected"),
        distortion_model=model,
        max_view_rms_px=_positive(top.get("max_view_rms_px", DEFAULT_MAX_VIEW_RMS_PX),
                                  f"{where}: max_view_rms_px"),
        max_handeye_rms_px=_positive(top.get("max_handeye_rms_px", DEFAULT_MAX_HANDEYE_RMS_PX),
                                     f"{where}: max_handeye_rms_px"),
        refine=_flag(top.get("refine", True), f"{where}: refine"))

    if not isinstance(top["cameras"], list) or not top["cameras"]:
        raise _fail(f"{where}: cameras", "must be a non-empty list", "list the cameras")
    kinematics: _Kinematics | None = None  # built on the first q_deg
    cameras, names = [], set()
    for c_index, node in enumerate(top["cameras"]):
        wc = f"{where}: cameras[{c_index}]"
        c = _mapping(node, wc, {"name", "width", "height", "views"}, set())
        name = _name(c["name"], f"{wc}.name", names)
        if not isinstance(c["views"], list):
            raise _fail(f"{wc}.views", "must be a list", "give one entry per image")
        views = []
        for v_index, view_node in enumerate(c["views"]):
            wv = f"{wc}.views[{v_index}]"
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
                    kinematics = _Kinematics(ee_frame, f"{where}: robot.ee_frame")
                X_RG = kinematics.X_RG(np.radians(_numbers(v["q_deg"], f"{wv}.q_deg", 6)))
            else:
                pose = _numbers(v["tcp_pose"], f"{wv}.tcp_pose", 6)
                X_RG = _transform(_exp(pose[3:]), pose[:3])
            views.append(View(image, X_RG))
        if len(views) < options["min_images"]:
            raise _fail(f"{wc}.views", f"camera {name!r} has {len(views)} images, fewer than "
                        f"min_images = {options['min_images']}",
                        "take more pictures of the board in varied poses")
        cameras.append(CameraViews(name, _integer(c["width"], f"{wc}.width", 16),
                                   _integer(c["height"], f"{wc}.height", 16), views))
    return Manifest(path, board, X_WR, cameras, **options)


# ---------------------------------------------------------------------------------------------
# Corners


def _patch_mean(grey: np.ndarray, uv: np.ndarray, half: int = 2) -> float | None:
    u, v = int(round(uv[0])), int(round(uv[1]))
    if not (half <= u < grey.shape[1] - half and half <= v < grey.shape[0] - half):
        return None
    return float(grey[v - half:v + half + 1, u - half:u + half + 1].mean())


def _canonical_order(grid: np.ndarray, grey: np.ndarray) -> np.ndarray | None:
    """The detected corners (rows, cols, 2) reordered to the board frame T, or None.

    OpenCV documents its order as row by row but not which outer corner it starts from (5.1
    starts next to a black square on these boards, without promising it), and a flipped order
    would pose the board turned by 180 deg, which hand-eye calibration cannot survive. So the
    order is checked: T's is the one whose grid is right-handed in the image (x turns clockwise
    into y: the printed side faces the camera) and whose origin is diagonal to a black square.
    With one odd and one even corner count exactly one of the four orders passes.
    """
    for candidate in (grid, grid[::-1, ::-1], grid[::-1, :], grid[:, ::-1]):
        o = candidate[0, 0]
        dx, dy = candidate[0, 1] - o, candidate[1, 0] - o
        if dx[0] * dy[1] - dx[1] * dy[0] <= 0:
            continue
        outer = _patch_mean(grey, o - 0.5 * dx - 0.5 * dy)  # the corner square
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
    """Sub-pixel inner corners (rows * cols, 2) in T's order, or None when the board is not seen.

    Pixel coordinates are OpenCV's: integers at pixel centres.
    """
    # Cheapest first: a global threshold takes milliseconds where the adaptive, normalised search
    # can take seconds on a 1024 x 768 frame; the slower ones only run when it fails.
    for flags in (0, cv2.CALIB_CB_ADAPTIVE_THRESH,
                  cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE):
        found, corners = cv2.findChessboardCorners(grey, (board.cols, board.rows), flags=flags)
        if found:
            break
    else:
        return None
    grid = corners.reshape(board.rows, board.cols, 2)
    # The refinement window must stay inside the squares around a corner.
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=-1).min())
    half = int(np.clip(0.35 * spacing, 2, 15))
    refined = cv2.cornerSubPix(grey, corners, (half, half), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4))
    ordered = _canonical_order(refined.reshape(board.rows, board.cols, 2), grey)
    return None if ordered is None else ordered.reshape(-1, 2).astype(float)


# ---------------------------------------------------------------------------------------------
# Calibration


def project(points_T: np.ndarray, R_CT: np.ndarray, p_CT: np.ndarray, K: np.ndarray,
            distortion: np.ndarray) -> np.ndarray:
    """OpenCV's camera model (as cv2.projectPoints) for n views at once: (n, N, 2) pixels.

    points_T (N, 3); R_CT (n, 3, 3); p_CT (n, 3); distortion [k1, k2, p1, p2, k3].
    """
    p_C = np.einsum("nij,kj->nki", R_CT, points_T) + p_CT[:, None, :]
    x, y = p_C[..., 0] / p_C[..., 2], p_C[..., 1] / p_C[..., 2]
    k1, k2, p1, p2, k3 = distortion
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]], axis=-1)


def _rms(residuals: np.ndarray) -> np.ndarray:
    """Per-view RMS of (n, N, 2) corner residuals."""
    return np.sqrt(np.mean(np.sum(residuals ** 2, axis=-1), axis=-1))


def _zhang(points_T: np.ndarray, uv: np.ndarray, size: tuple[int, int], model: str, where: str
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Step 1, cv2.calibrateCamera: K, distortion (5), every view's R_CT, p_CT, and its RMS."""
    try:
        _, K, distortion, rvecs, tvecs = cv2.calibrateCamera(
            [points_T.astype(np.float32)] * len(uv), list(uv.astype(np.float32)), size, None,
            None, flags=DISTORTION_MODELS[model][0],
            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12))
    except cv2.error as e:
        raise _fail(where, f"cv2.calibrateCamera failed ({e.err})",
                    "use more images with the board tilted 20-40 deg in varied directions") from e
    distortion = np.asarray(distortion, float).ravel()[:5]
    R_CT = np.array([_exp(r) for r in rvecs])
    p_CT = np.array([np.ravel(t) for t in tvecs])
    view_rms = _rms(uv - project(points_T, R_CT, p_CT, K, distortion))
    return K, distortion, R_CT, p_CT, view_rms


def _project_to_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


@dataclass
class _Chain:
    """The fixed-camera model: intrinsics, distortion, X_RC and X_GT (module docstring, 3)."""

    K: np.ndarray
    distortion: np.ndarray
    R_RC: np.ndarray
    p_RC: np.ndarray
    R_GT: np.ndarray
    p_GT: np.ndarray

    def moved(self, delta: np.ndarray, free: list[int]) -> "_Chain":
        """The chain moved by delta = [dfx, dfy, dcx, dcy, ddistortion[free], w_RC, dp_RC, w_GT,
        dp_GT]; rotations are perturbed on the right (w_RC in C, w_GT in T)."""
        K = self.K.copy()
        K[[0, 1, 0, 1], [0, 1, 2, 2]] += delta[:4]
        distortion = self.distortion.copy()
        distortion[free] += delta[4:4 + len(free)]
        w_RC, dp_RC, w_GT, dp_GT = delta[4 + len(free):].reshape(4, 3)
        return _Chain(K, distortion, self.R_RC @ _exp(w_RC), self.p_RC + dp_RC,
                      self.R_GT @ _exp(w_GT), self.p_GT + dp_GT)

    def residuals(self, points_T: np.ndarray, uv: np.ndarray, R_RG: np.ndarray,
                  p_RG: np.ndarray) -> np.ndarray:
        """Detected minus predicted corners (n, N, 2), each board posed by X_RC^-1 X_RG_i X_GT."""
        R_CR = self.R_RC.T
        R_CT = R_CR @ R_RG @ self.R_GT
        p_CT = (R_RG @ self.p_GT + p_RG - self.p_RC) @ R_CR.T
        return uv - project(points_T, R_CT, p_CT, self.K, self.distortion)


def _refine(chain: _Chain, points_T: np.ndarray, uv: np.ndarray, R_RG: np.ndarray,
            p_RG: np.ndarray, free: list[int], iterations: int = 50
            ) -> tuple[_Chain, np.ndarray]:
    """Step 3: Levenberg-Marquardt on the chain's reprojection error.

    Returns the refined chain and the covariance of `_Chain.moved`'s parameters (the inverse
    Gauss-Newton normal matrix times the residual variance).
    """
    n = 4 + len(free) + 12
    # Forward differences; the residuals are smooth, so ~1e-7 relative steps are accurate.
    steps = np.array([1e-4] * 4 + [1e-7] * len(free) + [1e-7] * 12)

    def jacobian(c: _Chain, r0: np.ndarray) -> np.ndarray:
        J = np.empty((r0.size, n))
        for j in range(n):
            d = np.zeros(n)
            d[j] = steps[j]
            J[:, j] = (c.moved(d, free).residuals(points_T, uv, R_RG, p_RG).ravel()
                       - r0) / steps[j]
        return J

    r = chain.residuals(points_T, uv, R_RG, p_RG).ravel()
    cost, damping = r @ r, 1e-3
    for _ in range(iterations):
        J = jacobian(chain, r)
        A, g = J.T @ J, J.T @ r
        while damping < 1e8:
            trial = chain.moved(np.linalg.solve(A + damping * np.diag(np.diag(A)), -g), free)
            r_trial = trial.residuals(points_T, uv, R_RG, p_RG).ravel()
            if r_trial @ r_trial < cost:
                break
            damping *= 10.0
        else:
            break  # no descent direction left: converged
        gain = (cost - r_trial @ r_trial) / cost
        chain, r, cost = trial, r_trial, r_trial @ r_trial
        damping = max(damping / 10.0, 1e-9)
        if gain < 1e-12:
            break
    J = jacobian(chain, r)
    return chain, np.linalg.inv(J.T @ J) * cost / max(r.size - n, 1)


def _detect(camera: CameraViews, manifest: Manifest) -> tuple[list[int], np.ndarray, list[str]]:
    """Corners of every view: indices of the views used, their corners (n, N, 2), skipped files."""
    board, used, corners, skipped = manifest.board, [], [], []
    for index, view in enumerate(camera.views):
        grey = read_grey(view.image)
        if grey.shape != (camera.height, camera.width):
            raise _fail(str(view.image), f"is {grey.shape[1]} x {grey.shape[0]} px but camera "
                        f"{camera.name!r} is {camera.width} x {camera.height}",
                        "fix the camera's width/height or the image in the manifest")
        uv = find_corners(grey, board)
        if uv is None:
            if not manifest.skip_undetected:
                raise _fail(str(view.image), f"no {board.cols} x {board.rows} chessboard found "
                            "(or its orientation is ambiguous)",
                            "retake it with the whole board and its white border in view, remove "
                            "it from the manifest, or set skip_undetected: true")
            skipped.append(view.image.name)
            continue
        used.append(index)
        corners.append(uv)
    if len(used) < manifest.min_images:
        raise _fail(f"{manifest.path}: camera {camera.name!r}",
                    f"only {len(used)} usable images, fewer than min_images = "
                    f"{manifest.min_images} (no board found in {', '.join(skipped)})",
                    "take more pictures with the whole board in view")
    return used, np.array(corners), skipped


def _check_rotations(X_RG: list[RigidTransform], where: str) -> None:
    """AX = XB needs robot rotations about at least two different axes (Park and Martin)."""
    R_0 = X_RG[0].rotation().matrix()
    axes = []
    for X in X_RG[1:]:
        w = cv2.Rodrigues(R_0.T @ X.rotation().matrix())[0].ravel()
        if np.linalg.norm(w) > np.radians(5.0):
            axes.append(w / np.linalg.norm(w))
    if len(axes) < 2 or np.linalg.svd(np.array(axes), compute_uv=False)[1] < 0.2:
        raise _fail(where, "the end effector's orientations hardly differ, or only about one axis, "
                    "so the camera pose is not determined",
                    "tilt the board 20-40 deg about varied axes between the images")


def calibrate_camera(camera: CameraViews, manifest: Manifest) -> CameraCalibration:
    """Steps 1-3 of the module docstring for one fixed camera."""
    used, uv, skipped = _detect(camera, manifest)
    points_T = manifest.board.points_T()
    size = (camera.width, camera.height)
    where = f"{manifest.path}: camera {camera.name!r}"
    K, distortion, R_CT, p_CT, view_rms = _zhang(points_T, uv, size, manifest.distortion_model,
                                                 where)
    bad = [k for k in np.argsort(view_rms)[::-1] if view_rms[k] > manifest.max_view_rms_px]
    if bad:
        # A board partly hidden or mis-detected puts a few corners pixels off.
        listing = ", ".join(f"{camera.views[used[k]].image.name} {view_rms[k]:.2f} px"
                            for k in bad)
        if not manifest.skip_undetected or len(used) - len(bad) < manifest.min_images:
            raise _fail(where,
                        f"corners reproject with RMS > max_view_rms_px = "
                        f"{manifest.max_view_rms_px} px in {listing}",
                        "look for a partly hidden or blurred board there; remove those images "
                        "or set skip_undetected: true")
        skipped += [camera.views[used[k]].image.name for k in bad]
        keep = [k for k in range(len(used)) if k not in bad]
        used, uv = [used[k] for k in keep], uv[keep]
        K, distortion, R_CT, p_CT, view_rms = _zhang(points_T, uv, size,
                                                     manifest.distortion_model, where)
    X_RG = [camera.views[i].X_RG for i in used]
    _check_rotations(X_RG, where)
    R_RG = np.array([X.rotation().matrix() for X in X_RG])
    p_RG = np.array([X.translation() for X in X_RG])

    # Step 2, eye-to-hand: OpenCV's "gripper2base" slot takes X_GR_i = X_RG_i^-1.
    X_GR = [X.inverse() for X in X_RG]
    R_RC, p_RC = cv2.calibrateHandEye(
        [X.rotation().matrix() for X in X_GR], [X.translation() for X in X_GR],
        list(R_CT), list(p_CT), method=cv2.CALIB_HAND_EYE_PARK)
    X_RC = _transform(R_RC, p_RC)
    mounts = [X_GR[k] @ X_RC @ _transform(R_CT[k], p_CT[k]) for k in range(len(used))]
    X_GT = _transform(_project_to_so3(sum(X.rotation().matrix() for X in mounts)),
                      np.mean([X.translation() for X in mounts], axis=0))
    chain = _Chain(K, distortion, X_RC.rotation().matrix(), X_RC.translation(),
                   X_GT.rotation().matrix(), X_GT.translation())
    chain_rms = _rms(chain.residuals(points_T, uv, R_RG, p_RG))
    handeye_rms = float(np.sqrt(np.mean(chain_rms ** 2)))
    if handeye_rms > manifest.max_handeye_rms_px:
        worst = ", ".join(f"{camera.views[used[k]].image.name} {chain_rms[k]:.1f} px"
                          for k in np.argsort(chain_rms)[::-1][:3])
        raise _fail(where,
                    f"the robot poses do not explain the images: posing the board by the robot "
                    f"reprojects with RMS {handeye_rms:.1f} px > max_handeye_rms_px = "
                    f"{manifest.max_handeye_rms_px} (worst: {worst})",
                    "check that each image has its own pose, the joint order and units (q_deg "
                    "in degrees, tcp_pose in metres and radians), robot.ee_frame, and that the "
                    "board did not move on the gripper")
    result = CameraCalibration(
        camera.name, camera.width, camera.height, K, distortion, X_RC, manifest.X_WR @ X_RC,
        X_GT, zhang_rms_px=float(np.sqrt(np.mean(view_rms ** 2))), handeye_rms_px=handeye_rms,
        K_zhang=K, X_WC_park=manifest.X_WR @ X_RC,
        images_used=[camera.views[i].image.name for i in used], images_skipped=skipped)
    if not manifest.refine:
        return result

    free = DISTORTION_MODELS[manifest.distortion_model][1]
    chain, covariance = _refine(chain, points_T, uv, R_RG, p_RG, free)
    result.K, result.distortion = chain.K, chain.distortion
    result.X_RC = _transform(chain.R_RC, chain.p_RC)
    result.X_GT = _transform(chain.R_GT, chain.p_GT)
    result.X_WC = manifest.X_WR @ result.X_RC
    result.refined_rms_px = float(np.sqrt(np.mean(
        _rms(chain.residuals(points_T, uv, R_RG, p_RG)) ** 2)))
    k = 4 + len(free)
    R_WR = manifest.X_WR.rotation().matrix()  # dp_RC is in R: rotate its covariance into W
    result.p_WC_std_m = np.sqrt(np.diag(R_WR @ covariance[k + 3:k + 6, k + 3:k + 6] @ R_WR.T))
    result.R_WC_std_deg = float(np.degrees(np.sqrt(
        np.linalg.eigvalsh(covariance[k:k + 3, k:k + 3]).max())))
    return result


def calibrate(directory: str | Path) -> list[CameraCalibration]:
    """Calibrates every camera of `directory/calibration.json`."""
    manifest = load_manifest(directory)
    return [calibrate_camera(camera, manifest) for camera in manifest.cameras]


# ---------------------------------------------------------------------------------------------
# The camera file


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
              "# integers; distortion [k1, k2, p1, p2, k3]. Read with drake_swing.calibration.\n")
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
        raise _fail(where, "needs exactly one of R_WC and rpy_WC_deg", "give the orientation once")
    if "rpy_WC_deg" in c:
        rpy = np.radians(_numbers(c["rpy_WC_deg"], f"{where}.rpy_WC_deg", 3))
        return RotationMatrix(RollPitchYaw(rpy)).matrix()
    rows = c["R_WC"]
    if not isinstance(rows, list) or len(rows) != 3:
        raise _fail(f"{where}.R_WC", f"must be 3 rows of 3 numbers, got {rows!r}",
                    "fix the value")
    R = np.array([_numbers(row, f"{where}.R_WC[{i}]", 3) for i, row in enumerate(rows)])
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise _fail(f"{where}.R_WC", "is not a rotation matrix (orthonormal to 1e-6, det +1)",
                    "copy all digits of the calibration, or give rpy_WC_deg instead")
    return R


def read_camera_file(path: str | Path) -> list[CameraEntry]:
    """The checked cameras of a camera file (module docstring), in file order."""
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
        where = f"{path}: cameras[{index}]"
        c = _mapping(node, where, {"name", "width", "height", "focal_px", "principal_point_px",
                                   "p_WC"}, {"R_WC", "rpy_WC_deg", "distortion", "diagnostics"})
        name = _name(c["name"], f"{where}.name", names)
        width = _integer(c["width"], f"{where}.width", 16)
        height = _integer(c["height"], f"{where}.height", 16)
        fx, fy = _numbers(c["focal_px"], f"{where}.focal_px", 2)
        cx, cy = _numbers(c["principal_point_px"], f"{where}.principal_point_px", 2)
        if not (fx > 0 and fy > 0):
            raise _fail(f"{where}.focal_px", f"must be > 0, got {[fx, fy]}", "fix the value")
        if not (0 <= cx < width and 0 <= cy < height):
            raise _fail(f"{where}.principal_point_px", f"{[cx, cy]} is outside the {width} x "
                        f"{height} image", "fix it or width/height")
        p_WC = _numbers(c["p_WC"], f"{where}.p_WC", 3)
        distortion = (_numbers(c["distortion"], f"{where}.distortion", 5)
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
    shifted = project(rays, np.eye(3)[None], np.zeros((1, 3)), cam.K, entry.distortion)[0]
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
            raise _fail(str(path), f"has no camera {config.name!r} (scenario cameras[{index}]), "
                        f"only {', '.join(entries)}",
                        "calibrate that camera or rename it to match the scenario")
        cam = entry.camera
        if (cam.width, cam.height) != (config.width, config.height):
            raise _fail(f"{path}: {config.name}", f"is {cam.width} x {cam.height} px but the "
                        f"scenario's is {config.width} x {config.height}",
                        "calibrate at the resolution the scenario streams")
        shift = distortion_shift_px(entry)
        if shift > max_distortion_px:
            raise _fail(f"{path}: {config.name}.distortion", f"moves the image border by up to "
                        f"{shift:.2f} px, more than the {max_distortion_px} px the estimator's "
                        "distortion-free pinhole tolerates",
                        "use a lens with less distortion or undistort the frames first")
        cameras.append(cam)
    return cameras


def run(images: str | Path, output: str | Path) -> list[CameraCalibration]:
    """`drake-swing calibrate`: calibrates from the directory `images`, writes `output`."""
    calibrations = calibrate(images)
    write_camera_file(output, calibrations, source=f"{Path(images).name}/{MANIFEST_NAME}")
    return calibrations


# ---------------------------------------------------------------------------------------------
# A rendered calibration set: the simulated station's "26 pictures per camera"

RENDER_BOARD = Chessboard(cols=9, rows=6, square_m=0.04)
# The board's face is this far out along tool0 z: in front of the gripper fingers and the
# cylinder (which end at 0.15 m), so nothing of the tool hides it.
BOARD_STANDOFF_M = 0.16


def board_mount(board: Chessboard) -> RigidTransform:
    """X_GT of the rendered board: centred on tool0's axis, its printed side facing along +z_G.

    R_GT = Rx(pi): z_T = -z_G points into the board; x_T = x_G.
    """
    width, height = (board.cols - 1) * board.square_m, (board.rows - 1) * board.square_m
    return RigidTransform(RotationMatrix.MakeXRotation(np.pi),
                          [-width / 2, height / 2, BOARD_STANDOFF_M])


def _board_extent_T(board: Chessboard) -> tuple[float, float, float, float]:
    """x0, x1, y0, y1 of the board with its one-square white border, in T."""
    s = board.square_m
    return -2 * s, (board.cols + 1) * s, -2 * s, (board.rows + 1) * s


def _add_board(plant: MultibodyPlant, frame: Frame, board: Chessboard,
               X_GT: RigidTransform) -> None:
    """Squares and a white border as coplanar boxes, the printed face at z_T = 0."""
    s, depth = board.square_m, 0.004
    X_BT = frame.GetFixedPoseInBodyFrame() @ X_GT
    black, white = np.array([0.03, 0.03, 0.03, 1.0]), np.array([0.95, 0.95, 0.95, 1.0])
    for a in range(board.cols + 1):
        for b in range(board.rows + 1):
            # Square (a, b) spans x in [(a-1)s, a s], y in [(b-1)s, b s]; (0, 0) is black.
            plant.RegisterVisualGeometry(
                frame.body(), X_BT @ RigidTransform([(a - 0.5) * s, (b - 0.5) * s, depth / 2]),
                Box(s, s, depth), f"board_{a}_{b}", black if (a + b) % 2 == 0 else white)
    x0, x1, y0, y1 = _board_extent_T(board)
    strips = [((x0 + x1) / 2, y0 + s / 2, x1 - x0, s), ((x0 + x1) / 2, y1 - s / 2, x1 - x0, s),
              (x0 + s / 2, (y0 + y1) / 2, s, y1 - y0 - 2 * s),
              (x1 - s / 2, (y0 + y1) / 2, s, y1 - y0 - 2 * s)]
    for k, (cx, cy, sx, sy) in enumerate(strips):
        plant.RegisterVisualGeometry(frame.body(), X_BT @ RigidTransform([cx, cy, depth / 2]),
                                     Box(sx, sy, depth), f"board_border_{k}", white)


def _board_samples_T(board: Chessboard) -> tuple[np.ndarray, np.ndarray]:
    """The board's four outer corners, and points every half square a quarter square inside."""
    x0, x1, y0, y1 = _board_extent_T(board)
    outline = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]])
    s = board.square_m
    gx, gy = np.meshgrid(np.arange(x0 + s / 4, x1 - s / 5, s / 2),
                         np.arange(y0 + s / 4, y1 - s / 5, s / 2))
    return outline, np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])


def _board_target(rng: np.random.Generator, cam: PinholeCamera, board: Chessboard
                  ) -> RigidTransform:
    """A random X_WT 1.2-1.7 m in front of `cam`, turned 20-40 deg away from facing it."""
    R_WC, p_WC = cam.X_WC
    K = cam.K
    u = K[0, 2] + rng.uniform(-0.28, 0.28) * cam.width
    v = K[1, 2] + rng.uniform(-0.22, 0.22) * cam.height
    ray_C = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
    centre_W = p_WC + R_WC @ (rng.uniform(1.2, 1.7) * ray_C)
    z = R_WC @ (ray_C / np.linalg.norm(ray_C))  # facing the camera: z_T along the ray
    x = R_WC[:, 0] - (R_WC[:, 0] @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    phi = rng.uniform(0.0, 2 * np.pi)
    tilt = _exp(np.radians(rng.uniform(20.0, 40.0)) * (np.cos(phi) * x + np.sin(phi) * y))
    R_WT = tilt @ np.column_stack([x, y, z]) @ RotationMatrix.MakeZRotation(
        np.radians(rng.uniform(-40.0, 40.0))).matrix()
    centre_T = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    return _transform(R_WT, centre_W - R_WT @ centre_T)


def _solve_ik(plant: MultibodyPlant, ee: Frame, X_WG: RigidTransform, q_home: np.ndarray
              ) -> np.ndarray | None:
    """Joint angles that put `ee` at X_WG (1 mm, 0.06 deg), nearest the home posture."""
    ik = InverseKinematics(plant)
    ik.AddPositionConstraint(ee, np.zeros(3), plant.world_frame(),
                             X_WG.translation() - 1e-3, X_WG.translation() + 1e-3)
    ik.AddOrientationConstraint(plant.world_frame(), X_WG.rotation(), ee, RotationMatrix(), 1e-3)
    prog = ik.get_mutable_prog()
    prog.AddQuadraticErrorCost(np.eye(6), q_home, ik.q())
    prog.SetInitialGuess(ik.q(), q_home)
    result = Solve(prog)
    return result.GetSolution(ik.q()) if result.is_success() else None


def render_calibration_set(scenario: Scenario, directory: str | Path, views_per_camera: int = 26,
                           board: Chessboard = RENDER_BOARD, seed: int = 0,
                           noise_std: float = 2.0, max_attempts: int = 300) -> Path:
    """Renders `views_per_camera` chessboard images per scenario camera and writes a manifest.

    The scene: the scenario's UR5 on its base pose, `board` fixed to tool0 at
    `board_mount(board)`, and each scenario camera as the station renders it (RgbdSensor,
    RenderEngineVtk, the pose and intrinsics of `camera_model`). Board poses are drawn in front
    of each camera (`_board_target`), reached by inverse kinematics near the home posture, and
    kept when the whole board is in the image, nothing is in front of it (depth image) and it is
    detected. Images get Gaussian noise of `noise_std` grey levels. Returns the manifest path.

    Measured on these images: Drake 1.51's RenderEngineVtk images the optical axis at
    (cx - 0.5, cy - 0.5) in OpenCV's pixel-centre convention (a sphere on the axis of a
    1024 x 768 camera with cx, cy = 511.5, 383.5 has its centroid at 511.0, 383.0), so the
    calibrated principal point of these images is about half a pixel up and left of the
    scenario's.
    """
    directory = Path(directory)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    parser = Parser(plant)
    add_package(parser.package_map())
    robot = parser.AddModels(url=UR5_URL)[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(UR5_BASE, robot),
                     robot_base_pose(scenario))
    ee = plant.GetFrameByName(DEFAULT_EE_FRAME, robot)
    X_GT = board_mount(board)
    _add_board(plant, ee, board, X_GT)
    plant.Finalize()
    params = RenderEngineVtkParams()
    params.default_clear_color = list(BACKGROUND_RGB)
    scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(params))
    sensors = {}
    for config in scenario.cameras:
        sensors[config.name] = add_camera(builder, scene_graph, config)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    q_home = np.radians(scenario.robot.home_q_deg)
    rng = np.random.default_rng(seed)
    outline_T, samples_T = _board_samples_T(board)

    cameras = []
    for config in scenario.cameras:
        cam, sensor = camera_model(config), sensors[config.name]
        sensor_context = sensor.GetMyContextFromRoot(context)
        (directory / config.name).mkdir(parents=True, exist_ok=True)
        views, rejected = [], {"ik": 0, "outside": 0, "occluded": 0, "undetected": 0}
        for _ in range(max_attempts):
            if len(views) == views_per_camera:
                break
            q = _solve_ik(plant, ee, _board_target(rng, cam, board) @ X_GT.inverse(), q_home)
            if q is None:
                rejected["ik"] += 1
                continue
            plant.SetPositions(plant_context, q)
            X_CT = _transform(cam.R_CW, cam.t_CW) @ ee.CalcPoseInWorld(plant_context) @ X_GT
            R_CT, p_CT = X_CT.rotation().matrix()[None], X_CT.translation()[None]
            uv = project(outline_T, R_CT, p_CT, cam.K, np.zeros(5))[0]
            if (uv.min() < 4 or uv[:, 0].max() > cam.width - 5
                    or uv[:, 1].max() > cam.height - 5):
                rejected["outside"] += 1
                continue
            # The arm can pass between the camera and the board: every sample of the board must
            # be the nearest surface on its pixel.
            uv = np.rint(project(samples_T, R_CT, p_CT, cam.K, np.zeros(5))[0]).astype(int)
            z = (samples_T @ R_CT[0].T + p_CT[0])[:, 2]
            depth = sensor.depth_image_32F_output_port().Eval(sensor_context).data[..., 0]
            if np.abs(depth[uv[:, 1], uv[:, 0]] - z).max() > 0.01:
                rejected["occluded"] += 1
                continue
            rgba = sensor.color_image_output_port().Eval(sensor_context).data
            grey = cv2.cvtColor(np.ascontiguousarray(rgba), cv2.COLOR_RGBA2GRAY)
            if noise_std > 0:
                grey = np.clip(np.rint(grey + rng.normal(0.0, noise_std, grey.shape)), 0, 255
                               ).astype(np.uint8)
            if find_corners(grey, board) is None:
                rejected["undetected"] += 1
                continue
            name = f"{config.name}/{len(views):02d}.png"
            cv2.imwrite(str(directory / name), grey)
            views.append({"image": name, "q_deg": np.degrees(q).tolist()})
        if len(views) < views_per_camera:
            raise RuntimeError(f"render_calibration_set: only {len(views)} usable board poses "
                               f"for {config.name} in {max_attempts} attempts ({rejected})")
        cameras.append({"name": config.name, "width": config.width, "height": config.height,
                        "views": views})
    manifest = {
        "board": {"inner_corners": [board.cols, board.rows], "square_m": board.square_m},
        "robot": {"p_WR": list(scenario.robot.p_WR), "yaw_WR_deg": scenario.robot.yaw_WR_deg,
                  "ee_frame": DEFAULT_EE_FRAME},
        "cameras": cameras,
    }
    path = directory / MANIFEST_NAME
    path.write_text(_manifest_text(manifest))
    return path


def _manifest_text(manifest: dict) -> str:
    """The manifest as JSON with one line per view, so that it reads as a table."""
    cameras = []
    for camera in manifest["cameras"]:
        head = json.dumps({k: v for k, v in camera.items() if k != "views"})[:-1]
        views = ",\n".join(f"    {json.dumps(v)}" for v in camera["views"])
        cameras.append(f'  {head}, "views": [\n{views}]}}')
    rest = ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in manifest.items()
                      if k != "cameras")
    return "{\n" + rest + ',\n "cameras": [\n' + ",\n".join(cameras) + "]\n}\n"
