"""A rendered calibration set: the simulated station's "26 pictures per camera" (paper 5.1).

`render_calibration_set` poses a chessboard on the simulated UR5's tool0 in front of each
scenario camera, renders it with the station's cameras and writes the images with a
`calibration.json` manifest that `drake-swing calibrate` reads, so the calibration is tested
end to end against known cameras. Test tooling: the product never imports it.
"""

import json
from pathlib import Path

import cv2
import numpy as np
from pydrake.geometry import Box, MakeRenderEngineVtk, RenderEngineVtkParams
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import Frame
from pydrake.solvers import Solve
from pydrake.systems.framework import DiagramBuilder

from drake_swing.calibration.chessboard import (
    DEFAULT_EE_FRAME,
    MANIFEST_NAME,
    Chessboard,
    find_corners,
    rotation_exp,
    transform,
)
from drake_swing.math.pinhole import PinholeCamera, project_opencv
from drake_swing.scenario import Scenario
from drake_swing.stations.cameras import BACKGROUND_RGB, VTK_RENDERER, add_camera, camera_model
from drake_swing.stations.ur5 import add_ur5, robot_base_pose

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
    tilt = rotation_exp(np.radians(rng.uniform(20.0, 40.0)) * (np.cos(phi) * x + np.sin(phi) * y))
    R_WT = tilt @ np.column_stack([x, y, z]) @ RotationMatrix.MakeZRotation(
        np.radians(rng.uniform(-40.0, 40.0))).matrix()
    centre_T = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    return transform(R_WT, centre_W - R_WT @ centre_T)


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

    The cameras are the station's (drake_swing.stations.cameras.add_camera), which corrects
    for the renderer's pixel-corner convention, so the calibrated principal point of these
    images is the scenario's.
    """
    directory = Path(directory)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    robot = add_ur5(plant, robot_base_pose(scenario))
    ee = plant.GetFrameByName(DEFAULT_EE_FRAME, robot)
    X_GT = board_mount(board)
    _add_board(plant, ee, board, X_GT)
    plant.Finalize()
    params = RenderEngineVtkParams()
    params.default_clear_color = list(BACKGROUND_RGB)
    scene_graph.AddRenderer(VTK_RENDERER, MakeRenderEngineVtk(params))
    sensors = {}
    for config in scenario.cameras:
        sensors[config.name] = add_camera(builder, scene_graph, config, VTK_RENDERER)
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
            X_CT = transform(cam.R_CW, cam.t_CW) @ ee.CalcPoseInWorld(plant_context) @ X_GT
            R_CT, p_CT = X_CT.rotation().matrix()[None], X_CT.translation()[None]
            uv = project_opencv(outline_T, R_CT, p_CT, cam.K, np.zeros(5))[0]
            if (uv.min() < 4 or uv[:, 0].max() > cam.width - 5
                    or uv[:, 1].max() > cam.height - 5):
                rejected["outside"] += 1
                continue
            # The arm can pass between the camera and the board: every sample of the board must
            # be the nearest surface on its pixel.
            uv = np.rint(project_opencv(samples_T, R_CT, p_CT, cam.K, np.zeros(5))[0]).astype(int)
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
