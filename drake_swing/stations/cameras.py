"""The station's cameras: the ideal pinhole model of a scenario camera, its rendering sensor,
and the camera models the estimator uses (the calibration file, or the ideal ones).
"""

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    RenderCameraCore,
)
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from drake_swing.math.pinhole import PinholeCamera, intrinsics, look_at
from drake_swing.scenario import Scenario, ScenarioError, StationCameraConfig
from drake_swing.stations.scene_renderer import RENDERER_NAME as RASTER
from drake_swing.stations.scene_renderer import RasterCamera
from drake_swing.systems.estimator import CameraErrorConfig

VTK_RENDERER = "vtk"
BACKGROUND_RGB = (0.82, 0.84, 0.86)
RENDER_PIXEL_OFFSET = 0.5  # OpenCV principal point + this = Drake CameraInfo's (see add_camera)


def camera_model(config: StationCameraConfig) -> PinholeCamera:
    """The ideal pinhole model of a scenario camera (what a perfect calibration would give)."""
    K = intrinsics(*config.focal_px, *config.principal_point_px)
    return PinholeCamera.from_pose(K, look_at(config.p_WC, config.p_WT), config.p_WC,
                                   config.width, config.height)


def add_camera(builder: DiagramBuilder, scene_graph, config: StationCameraConfig,
               renderer: str) -> RgbdSensor | RasterCamera:
    """A scenario camera: with `renderer` = VTK_RENDERER an RgbdSensor rendering with the scene
    graph's VTK renderer, with "raster" drake_swing.stations.scene_renderer's RasterCamera (the
    colour, 32-bit depth and label ports of the same names, the same camera description, and it
    reads CameraInfo as VTK does)."""
    fx, fy = config.focal_px
    # The scenario's principal point is in OpenCV's pixel convention (integers at pixel
    # centres, drake_swing.math.pinhole). Drake 1.51's VTK renderer puts integers at pixel corners:
    # an image rendered with CameraInfo cx shows the optical axis at cx - 0.5 in OpenCV
    # coordinates (measured: tests/test_simulated_world.py and the chessboard calibration).
    cx, cy = (c + RENDER_PIXEL_OFFSET for c in config.principal_point_px)
    core = RenderCameraCore(renderer, CameraInfo(config.width, config.height, fx, fy, cx, cy),
                            ClippingRange(0.05, 20.0), RigidTransform())
    X_WC = RigidTransform(RotationMatrix(look_at(config.p_WC, config.p_WT)), config.p_WC)
    camera_type = RasterCamera if renderer == RASTER else RgbdSensor
    extra = {"clear_color": BACKGROUND_RGB} if renderer == RASTER else {}
    sensor = builder.AddNamedSystem(config.name, camera_type(
        scene_graph.world_frame_id(), X_WC, ColorRenderCamera(core, False),
        DepthRenderCamera(core, DepthRange(0.06, 19.0)), **extra))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def with_pose_error(camera: PinholeCamera, error: CameraErrorConfig) -> PinholeCamera:
    """`camera` with its pose off by `error` (drake_swing.scenario.CameraErrorConfig)."""
    R_WC, p_WC = camera.X_WC
    R_error = RotationMatrix(RollPitchYaw(np.radians(error.rpy_error_deg))).matrix()
    return PinholeCamera.from_pose(camera.K, R_WC @ R_error, p_WC + np.asarray(error.p_error_m),
                                   camera.width, camera.height)


def estimator_cameras(scenario: Scenario, ideal: dict[str, PinholeCamera]
                      ) -> list[PinholeCamera]:
    """The estimator's camera models: the calibration file if the scenario names one, else the
    ideal models of the scenario cameras (`ideal`, by name); then `estimator.camera_errors`."""
    if not scenario.estimator.camera_file:
        cameras = [ideal[c.name] for c in scenario.cameras]
    else:
        from drake_swing.calibration.camera_file import cameras_from_file

        try:
            cameras = cameras_from_file(scenario.estimator.camera_file, scenario)
        except ValueError as e:
            raise ScenarioError(f"scenario key estimator.camera_file: {e}") from e
    errors = {err.camera: err for err in scenario.estimator.camera_errors}
    return [with_pose_error(cam, errors[c.name]) if c.name in errors else cam
            for cam, c in zip(cameras, scenario.cameras, strict=True)]
