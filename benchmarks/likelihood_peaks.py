"""Where the estimator's eq. 29 likelihood peaks on a noiseless rendered image, per renderer.

Run: `.venv/bin/python benchmarks/likelihood_peaks.py [--renderers vtk raster] [--robot-home]
[--half-range-deg 0.15] [--supersample K]`.
Renders both cameras with the trolley at a few poses (robot far away unless --robot-home, no
image noise), then scores poses moved along each of phi_x, phi_y, phi_z around the truth with the
estimator's observation model (blur, contrast, tempered log-likelihood) and prints how far the
peak of each axis' profile (a parabola through the samples around the best one) lies from the
true angle, in degrees (a peak at the edge of the +-half range is reported as "edge": widen
it). A renderer the model agrees with would give 0; the spread between
renderers says how much the image's sub-pixel appearance moves the estimate.

`--supersample K` renders each camera at K times its resolution (focal length and principal
point scaled, so every low-resolution pixel is K x K high-resolution ones) and averages each
K x K block back down (OpenCV's INTER_AREA): each pixel then integrates its area, as a camera's
pixel does, instead of being sampled at one point. It shows what a renderer's sampling does to
the peaks (VTK samples each pixel at a point, the raster covers the outlines' areas).
"""

import argparse
from dataclasses import replace

import cv2
import numpy as np

from drake_swing.estimation.observation import ObservationModel
from drake_swing.scenario import RENDERERS, Scenario, StationCameraConfig, load_scenario
from drake_swing.stations.cameras import camera_model
from drake_swing.stations.simulated_world import World, build_world

POSES_DEG = ((0.249, 4.0, 0.0), (0.249, -2.0, 0.0), (1.0, 0.0, 0.5))
SAMPLES = 61


def scaled_camera(config: StationCameraConfig, k: int) -> StationCameraConfig:
    """The camera at k times the resolution: its pixel (u, v) covers pixels k u .. k u + k - 1
    of the scaled one, whose centre (OpenCV's convention, integers at centres) is k u + (k-1)/2."""
    return replace(config, width=k * config.width, height=k * config.height,
                   focal_px=[k * f for f in config.focal_px],
                   principal_point_px=[k * c + (k - 1) / 2 for c in config.principal_point_px])


def render_greys(scenario: Scenario, k: int) -> tuple[list[np.ndarray], World]:
    """Noiseless grey images of the scenario's cameras, rendered at k times their resolution
    and area-averaged back to it (k = 1: as rendered), and the world that rendered them."""
    rendered = replace(scenario, cameras=[scaled_camera(c, k) for c in scenario.cameras])
    world = build_world(rendered)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, rendered)
    greys = []
    for config in scenario.cameras:
        sensor = world.diagram.GetSubsystemByName(config.name)
        rgba = sensor.color_image_output_port().Eval(sensor.GetMyContextFromRoot(context)).data
        grey = cv2.cvtColor(np.ascontiguousarray(rgba), cv2.COLOR_RGBA2GRAY)
        if k > 1:  # the mean of each k x k block, rounded to the camera's 8 bits
            grey = cv2.resize(grey.astype(np.float32), (config.width, config.height),
                              interpolation=cv2.INTER_AREA)
            grey = np.clip(np.rint(grey), 0, 255).astype(np.uint8)
        greys.append(grey)
    return greys, world


def peaks(renderer: str, phi_deg: tuple[float, float, float], robot_home: bool,
          half_range_deg: float = 0.15, supersample: int = 1) -> np.ndarray:
    """Peak offsets (deg) of the likelihood along each axis for the image of pose phi_deg."""
    robot = "" if robot_home else "robot: {p_WR: [4.0, 4.0, 0.5]}\n"
    scenario = load_scenario(scenario_text=f"""
simulation: {{renderer: {renderer}}}
camera_timing: {{noise_std: 0.0}}
trolley: {{initial_angles_deg: {list(phi_deg)}}}
{robot}""")
    greys, world = render_greys(scenario, supersample)
    # The model sees the images at the scenario's resolution: its cameras, not the world's.
    model = ObservationModel(world.geometry.segments_B, scenario.trolley.p_WP,
                             [camera_model(c) for c in scenario.cameras],
                             scenario.estimator.observation)
    images = model.prepare(greys)
    d = np.linspace(-half_range_deg, half_range_deg, SAMPLES)
    out = []
    for axis in range(3):
        phi = np.tile(np.radians(phi_deg), (SAMPLES, 1))
        phi[:, axis] += np.radians(d)
        ll = model.log_likelihood(phi, images)
        best = int(np.argmax(ll))
        if best in (0, SAMPLES - 1):
            out.append(np.nan)  # at the edge: the peak lies beyond the range
            continue
        near = slice(max(best - 6, 0), best + 7)
        a, b, _ = np.polyfit(d[near], ll[near], 2)
        out.append(-b / (2 * a))
    return np.array(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--renderers", nargs="+", choices=RENDERERS, default=list(RENDERERS))
    parser.add_argument("--half-range-deg", type=float, default=0.15,
                        help="the profiles' half range about the truth (default 0.15 deg)")
    parser.add_argument("--robot-home", action="store_true",
                        help="leave the robot at home (it occludes part of the trolley)")
    parser.add_argument("--supersample", type=int, default=1, metavar="K",
                        help="render at K times the resolution and area-average back down "
                        "(default 1: as rendered)")
    args = parser.parse_args()
    if not args.half_range_deg > 0:
        parser.error(f"--half-range-deg {args.half_range_deg}: must be > 0 deg")
    if args.supersample < 1:
        parser.error(f"--supersample {args.supersample}: must be an integer >= 1")
    print(f"likelihood peak - true angle (deg), phi_x phi_y phi_z; robot "
          f"{'at home' if args.robot_home else 'far away'}; supersampled {args.supersample} x "
          f"{args.supersample}")
    for phi in POSES_DEG:
        for renderer in args.renderers:
            offsets = peaks(renderer, phi, args.robot_home, args.half_range_deg,
                            args.supersample)
            print(f"pose {phi} {renderer:>6}: " + " ".join(
                "edge" if np.isnan(x) else f"{x:+.4f}" for x in offsets))


if __name__ == "__main__":
    main()
