"""Camera calibration from chessboard images: intrinsics and the poses of fixed cameras.

Paper 5.1: a chessboard on the robot's end effector, 26 pictures per camera, intrinsics by
OpenCV, camera poses by Park and Martin's AX = XB method. `calibrate_to_file()` (`drake-swing
calibrate`) does both from a directory of images and robot poses and writes a camera file.

The maths
---------
Camera model: the pinhole of drake_swing.math.pinhole (eq. 22-25) plus OpenCV's lens distortion. A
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
`calibrate_to_file` writes the camera file of drake_swing.calibration.camera_file (its docstring
has the format), which the estimator reads through `estimator.camera_file`.

Every problem with the inputs raises ValueError naming the file and field and the fix.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant

from drake_swing.calibration.camera_file import CameraCalibration, write_camera_file
from drake_swing.calibration.fields import (
    fail,
    flag,
    integer,
    mapping,
    numbers,
    positive,
    unique_name,
)
from drake_swing.math.pinhole import project_opencv
from drake_swing.math.so3 import so3_exp, so3_log
from drake_swing.stations.ur5 import UR5_URL, add_ur5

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


# ---------------------------------------------------------------------------------------------
# The manifest


def transform(R: np.ndarray, p: np.ndarray) -> RigidTransform:
    return RigidTransform(RotationMatrix(np.asarray(R, float)), np.asarray(p, float).ravel())


def rotation_exp(w: np.ndarray) -> np.ndarray:
    """The rotation matrix of an axis-angle vector (UR's rotation vectors, perturbations)."""
    return so3_exp(w).matrix()


class _Kinematics:
    """Forward kinematics X_RG(q) of the project's UR5 model (its base_link is R)."""

    def __init__(self, ee_frame: str, where: str) -> None:
        self._plant = MultibodyPlant(0.0)
        robot = add_ur5(self._plant)
        if not self._plant.HasFrameNamed(ee_frame, robot):
            raise fail(where, f"the UR5 model {UR5_URL} has no frame {ee_frame!r}",
                        f"use e.g. {DEFAULT_EE_FRAME!r} or 'cylinder_mouth'")
        self._plant.Finalize()
        self._ee = self._plant.GetFrameByName(ee_frame, robot)
        self._context = self._plant.CreateDefaultContext()

    def X_RG(self, q: np.ndarray) -> RigidTransform:
        self._plant.SetPositions(self._context, q)
        return self._ee.CalcPoseInWorld(self._context)


def _load_board(node: object, where: str) -> Chessboard:
    b = mapping(node, where, {"inner_corners", "square_m"}, set())
    corners = b["inner_corners"]
    if not (isinstance(corners, list) and len(corners) == 2):
        raise fail(f"{where}.inner_corners", f"must be [cols, rows], got {corners!r}",
                    "count the inner corners along each side")
    cols = integer(corners[0], f"{where}.inner_corners[0]", 3)
    rows = integer(corners[1], f"{where}.inner_corners[1]", 3)
    if (cols + rows) % 2 == 0:
        raise fail(f"{where}.inner_corners", f"{[cols, rows]} looks the same turned by 180 deg",
                    "use a board with one odd and one even count of inner corners, e.g. [9, 6]")
    return Chessboard(cols, rows, positive(b["square_m"], f"{where}.square_m"))


def load_manifest(directory: str | Path) -> Manifest:
    """Reads and checks `directory/calibration.json` (module docstring)."""
    directory = Path(directory)
    path = directory / MANIFEST_NAME
    if not directory.is_dir():
        raise fail(str(directory), "is not a directory",
                    f"pass the directory that holds {MANIFEST_NAME} and the images")
    if not path.is_file():
        raise fail(str(path), "no such file",
                    "write the manifest described in drake_swing.calibration.chessboard")
    try:
        raw = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise fail(str(path), f"not valid JSON ({e})", "fix the syntax") from e
    except UnicodeDecodeError as e:
        raise fail(str(path), f"not UTF-8 text (byte {e.start})", "save it as UTF-8 JSON") from e
    where = str(path)
    top = mapping(raw, where, {"board", "robot", "cameras"},
                   {"min_images", "skip_undetected", "distortion_model", "max_view_rms_px",
                    "max_handeye_rms_px", "refine"})
    board = _load_board(top["board"], f"{where}: board")
    r = mapping(top["robot"], f"{where}: robot", {"p_WR", "yaw_WR_deg"}, {"ee_frame"})
    yaw = numbers([r["yaw_WR_deg"]], f"{where}: robot.yaw_WR_deg", 1)[0]
    X_WR = RigidTransform(RotationMatrix.MakeZRotation(np.radians(yaw)),
                          numbers(r["p_WR"], f"{where}: robot.p_WR", 3))
    ee_frame = r.get("ee_frame", DEFAULT_EE_FRAME)
    if not isinstance(ee_frame, str):
        raise fail(f"{where}: robot.ee_frame", f"must be a frame name, got {ee_frame!r}",
                    "fix the value")
    model = top.get("distortion_model", DEFAULT_DISTORTION_MODEL)
    if model not in DISTORTION_MODELS:
        raise fail(f"{where}: distortion_model", f"{model!r} is unknown",
                    f"use one of {', '.join(DISTORTION_MODELS)}")
    options = dict(
        min_images=integer(top.get("min_images", DEFAULT_MIN_IMAGES),
                            f"{where}: min_images", 3),
        skip_undetected=flag(top.get("skip_undetected", False), f"{where}: skip_undetected"),
        distortion_model=model,
        max_view_rms_px=positive(top.get("max_view_rms_px", DEFAULT_MAX_VIEW_RMS_PX),
                                  f"{where}: max_view_rms_px"),
        max_handeye_rms_px=positive(top.get("max_handeye_rms_px", DEFAULT_MAX_HANDEYE_RMS_PX),
                                     f"{where}: max_handeye_rms_px"),
        refine=flag(top.get("refine", True), f"{where}: refine"))

    if not isinstance(top["cameras"], list) or not top["cameras"]:
        raise fail(f"{where}: cameras", "must be a non-empty list", "list the cameras")
    kinematics: _Kinematics | None = None  # built on the first q_deg
    cameras, names = [], set()
    for c_index, node in enumerate(top["cameras"]):
        wc = f"{where}: cameras[{c_index}]"
        c = mapping(node, wc, {"name", "width", "height", "views"}, set())
        name = unique_name(c["name"], f"{wc}.name", names)
        if not isinstance(c["views"], list):
            raise fail(f"{wc}.views", "must be a list", "give one entry per image")
        views = []
        for v_index, view_node in enumerate(c["views"]):
            wv = f"{wc}.views[{v_index}]"
            v = mapping(view_node, wv, {"image"}, {"q_deg", "tcp_pose"})
            if ("q_deg" in v) == ("tcp_pose" in v):
                raise fail(wv, "needs exactly one of q_deg and tcp_pose",
                            "give the robot pose of this image once")
            if not isinstance(v["image"], str):
                raise fail(f"{wv}.image", f"must be a file name, got {v['image']!r}",
                            "fix the value")
            image = directory / v["image"]
            if not image.is_file():
                raise fail(f"{wv}.image", f"{image}: no such file",
                            "copy the image there or fix its name in the manifest")
            if "q_deg" in v:
                if kinematics is None:
                    kinematics = _Kinematics(ee_frame, f"{where}: robot.ee_frame")
                X_RG = kinematics.X_RG(np.radians(numbers(v["q_deg"], f"{wv}.q_deg", 6)))
            else:
                pose = numbers(v["tcp_pose"], f"{wv}.tcp_pose", 6)
                X_RG = transform(rotation_exp(pose[3:]), pose[:3])
            views.append(View(image, X_RG))
        if len(views) < options["min_images"]:
            raise fail(f"{wc}.views", f"camera {name!r} has {len(views)} images, fewer than "
                        f"min_images = {options['min_images']}",
                        "take more pictures of the board in varied poses")
        cameras.append(CameraViews(name, integer(c["width"], f"{wc}.width", 16),
                                   integer(c["height"], f"{wc}.height", 16), views))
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
        raise fail(str(path), "cannot be read as an image", "replace it with a PNG or JPEG")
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
        raise fail(where, f"cv2.calibrateCamera failed ({e.err})",
                    "use more images with the board tilted 20-40 deg in varied directions") from e
    distortion = np.asarray(distortion, float).ravel()[:5]
    R_CT = np.array([rotation_exp(r) for r in rvecs])
    p_CT = np.array([np.ravel(t) for t in tvecs])
    view_rms = _rms(uv - project_opencv(points_T, R_CT, p_CT, K, distortion))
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
        return _Chain(K, distortion, self.R_RC @ rotation_exp(w_RC), self.p_RC + dp_RC,
                      self.R_GT @ rotation_exp(w_GT), self.p_GT + dp_GT)

    def residuals(self, points_T: np.ndarray, uv: np.ndarray, R_RG: np.ndarray,
                  p_RG: np.ndarray) -> np.ndarray:
        """Detected minus predicted corners (n, N, 2), each board posed by X_RC^-1 X_RG_i X_GT."""
        R_CR = self.R_RC.T
        R_CT = R_CR @ R_RG @ self.R_GT
        p_CT = (R_RG @ self.p_GT + p_RG - self.p_RC) @ R_CR.T
        return uv - project_opencv(points_T, R_CT, p_CT, self.K, self.distortion)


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
            raise fail(str(view.image), f"is {grey.shape[1]} x {grey.shape[0]} px but camera "
                        f"{camera.name!r} is {camera.width} x {camera.height}",
                        "fix the camera's width/height or the image in the manifest")
        uv = find_corners(grey, board)
        if uv is None:
            if not manifest.skip_undetected:
                raise fail(str(view.image), f"no {board.cols} x {board.rows} chessboard found "
                            "(or its orientation is ambiguous)",
                            "retake it with the whole board and its white border in view, remove "
                            "it from the manifest, or set skip_undetected: true")
            skipped.append(view.image.name)
            continue
        used.append(index)
        corners.append(uv)
    if len(used) < manifest.min_images:
        raise fail(f"{manifest.path}: camera {camera.name!r}",
                    f"only {len(used)} usable images, fewer than min_images = "
                    f"{manifest.min_images} (no board found in {', '.join(skipped)})",
                    "take more pictures with the whole board in view")
    return used, np.array(corners), skipped


def _check_rotations(X_RG: list[RigidTransform], where: str) -> None:
    """AX = XB needs robot rotations about at least two different axes (Park and Martin)."""
    R_0 = X_RG[0].rotation().matrix()
    axes = []
    for X in X_RG[1:]:
        w = so3_log(RotationMatrix(R_0.T @ X.rotation().matrix()))
        if np.linalg.norm(w) > np.radians(5.0):
            axes.append(w / np.linalg.norm(w))
    if len(axes) < 2 or np.linalg.svd(np.array(axes), compute_uv=False)[1] < 0.2:
        raise fail(where, "the end effector's orientations hardly differ, or only about one axis, "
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
            raise fail(where,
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
    X_RC = transform(R_RC, p_RC)
    mounts = [X_GR[k] @ X_RC @ transform(R_CT[k], p_CT[k]) for k in range(len(used))]
    X_GT = transform(_project_to_so3(sum(X.rotation().matrix() for X in mounts)),
                      np.mean([X.translation() for X in mounts], axis=0))
    chain = _Chain(K, distortion, X_RC.rotation().matrix(), X_RC.translation(),
                   X_GT.rotation().matrix(), X_GT.translation())
    chain_rms = _rms(chain.residuals(points_T, uv, R_RG, p_RG))
    handeye_rms = float(np.sqrt(np.mean(chain_rms ** 2)))
    if handeye_rms > manifest.max_handeye_rms_px:
        worst = ", ".join(f"{camera.views[used[k]].image.name} {chain_rms[k]:.1f} px"
                          for k in np.argsort(chain_rms)[::-1][:3])
        raise fail(where,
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
    result.X_RC = transform(chain.R_RC, chain.p_RC)
    result.X_GT = transform(chain.R_GT, chain.p_GT)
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


def calibrate_to_file(images: str | Path, output: str | Path) -> list[CameraCalibration]:
    """Calibrates from the directory `images`, writes `output`."""
    calibrations = calibrate(images)
    write_camera_file(output, calibrations, source=f"{Path(images).name}/{MANIFEST_NAME}")
    return calibrations
