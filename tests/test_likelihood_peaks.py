"""benchmarks/likelihood_peaks.py: its supersampled cameras and images."""

from pathlib import Path

import numpy as np
import pytest

from drake_swing.scenario import load_scenario
from drake_swing.stations.cameras import camera_model
from drake_swing.testing.support import load_script

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "likelihood_peaks.py"


@pytest.mark.parametrize("k", [2, 4])
def test_a_scaled_camera_sees_each_pixel_as_a_block_of_k_by_k(k):
    scaled_camera = load_script(_PATH).scaled_camera
    config = load_scenario().cameras[0]
    ideal, scaled = camera_model(config), camera_model(scaled_camera(config, k))
    assert (scaled.width, scaled.height) == (k * config.width, k * config.height)
    p_W = np.array([[0.0, 0.55, 0.95], [0.3, 0.4, 1.2], [-0.2, 0.7, 0.6]])
    # Pixel u of the camera spans u - 1/2 .. u + 1/2, i.e. scaled pixels k u .. k u + k - 1
    # (edges at k (u - 1/2) - 1/2 .. k (u + 1/2) - 1/2), whose middle is k u + (k - 1) / 2.
    np.testing.assert_allclose(scaled.project(p_W), k * ideal.project(p_W) + (k - 1) / 2,
                               atol=1e-9)


@pytest.mark.slow  # renders the station's cameras
def test_supersampled_raster_images_are_the_raster_images_to_a_grey_level():
    # The raster already covers its outlines' areas, so rendering it at 2x and averaging each
    # 2 x 2 block changes the image only at the edges, by little (measured: 0.22 / 0.23 grey
    # levels on average, 1.8 / 2.0 % of the pixels; with the scaled principal point a quarter
    # pixel off, k c instead of k c + (k - 1) / 2, 0.50 / 0.48).
    render_greys = load_script(_PATH).render_greys
    scenario = load_scenario(scenario_text="{simulation: {renderer: raster}, "
                             "camera_timing: {noise_std: 0.0}}")
    (once_images, _), (twice_images, _) = render_greys(scenario, 1), render_greys(scenario, 2)
    for once, twice in zip(once_images, twice_images, strict=True):
        assert twice.shape == once.shape == (768, 1024) and twice.dtype == np.uint8
        diff = np.abs(twice.astype(int) - once.astype(int))
        assert np.mean(diff) < 0.3 and np.mean(diff > 0) < 0.03, (
            f"mean |diff| {np.mean(diff):.3f}, {np.mean(diff > 0):.3%} of the pixels differ")
