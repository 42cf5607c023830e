"""The observation model (eq. 29): kernel vs reference, peak, ghosts, occlusion, bad input."""

import itertools
import math

import cv2
import numpy as np
import pytest

from drake_swing.estimation.observation import (
    ObservationConfig,
    ObservationModel,
    _camera_matrices,
    contrast,
    log_likelihood,
    sample_points,
)
from drake_swing.math.euler import rotation_xyz
from drake_swing.math.pinhole import PinholeCamera, intrinsics, segments_in_world
from drake_swing.math.trolley import load_geometry
from drake_swing.scenario import load_scenario
from drake_swing.stations.cameras import camera_model
from drake_swing.testing.observation_reference import contrast_reference

BACKGROUND, BAR, NOISE = 213, 25, 2.0  # grey levels of the rendered scene (light wall, dark bars)
T = ObservationConfig().temperature
# A 5 x 5 x 5 grid of +-0.5 deg perturbations (0.25 deg steps); index 62 is the unperturbed pose.
STEPS = np.radians([-0.5, -0.25, 0.0, 0.25, 0.5])
GRID_INDEX = np.array(list(itertools.product(range(5), repeat=3)))
TRUTH = 62


@pytest.fixture(scope="module")
def station():
    scenario = load_scenario()
    cameras = [camera_model(c) for c in scenario.cameras]
    segments_B = load_geometry().segments_B
    return cameras, segments_B, sample_points(segments_B, 8), np.array(scenario.trolley.p_WP)


def _draw(station, phi, rng, camera_index):
    """The trolley at phi as dark 4-px anti-aliased lines on a light, noisy background."""
    cameras, segments_B, _, p_WP = station
    camera = cameras[camera_index]
    image = np.full((camera.height, camera.width), BACKGROUND, np.uint8)
    for p, q in camera.project(segments_in_world(rotation_xyz(phi), p_WP, segments_B)):
        # shift=4: sub-pixel endpoints in 1/16 px.
        cv2.line(image, tuple(np.round(16 * p).astype(int)), tuple(np.round(16 * q).astype(int)),
                 BAR, 4, cv2.LINE_AA, shift=4)
    return _noisy(image, rng)


def _noisy(image, rng):
    return np.clip(image + rng.normal(0.0, NOISE, image.shape), 0, 255).round().astype(np.uint8)


def _rms_px(station, phi_a, phi_b, camera_indices=(0, 1)):
    """RMS image distance between the sample points posed at phi_a and at phi_b."""
    cameras, _, points_B, p_WP = station
    d2 = []
    for c in camera_indices:
        a, b = (cameras[c].project(p_WP + points_B.reshape(-1, 3) @ rotation_xyz(phi).T)
                for phi in (phi_a, phi_b))
        d2.append(np.sum((a - b) ** 2, -1))
    return float(np.sqrt(np.mean(np.concatenate(d2))))


def _score(station, phi, images, config=None):
    """Eq. 29 as the product scores a frame: images prepared (blurred), then contrast."""
    cameras, segments_B, points_B, p_WP = station
    config = config or ObservationConfig()
    prepared = ObservationModel(segments_B, p_WP, cameras, config).prepare(images)
    return contrast(phi, p_WP, points_B, segments_B, cameras, prepared, config)


def test_sample_points_lie_strictly_inside_the_segments():
    segments = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]], [[0.0, 1.0, 2.0], [0.0, 1.0, -2.0]]])
    points = sample_points(segments, 4)
    assert points.shape == (2, 4, 3)
    np.testing.assert_allclose(points[0, :, 0], [0.125, 0.375, 0.625, 0.875])
    np.testing.assert_allclose(points[1, :, 2], [1.5, 0.5, -0.5, -1.5])


@pytest.mark.parametrize("parallel", [False, True])
def test_kernel_matches_the_numpy_reference(station, parallel):
    cameras, segments_B, points_B, p_WP = station
    rng = np.random.default_rng(7)
    drawn = [_draw(station, np.radians([3.0, -2.0, 4.0]), rng, c) for c in range(2)]
    random = [rng.integers(0, 256, (c.height, c.width), dtype=np.uint8) for c in cameras]
    # Wide spread: many particles have part of the model outside the image. 130 particles: not a
    # multiple of the kernel's block of 64.
    phi = np.radians([3.0, -2.0, 4.0]) + rng.normal(0.0, 0.35, (130, 3))
    configs = [ObservationConfig(parallel=parallel),
               ObservationConfig(sides=1, parallel=parallel),
               ObservationConfig(contrast_cap_grey=np.inf, lambda_px=3.5, parallel=parallel)]
    for config, images in itertools.product(configs, [drawn, random, [None, drawn[1]],
                                                     [random[0], None]]):
        score, n = contrast(phi, p_WP, points_B, segments_B, cameras, images, config)
        ref_score, ref_n = contrast_reference(phi, p_WP, points_B, segments_B, cameras, images,
                                              config)
        np.testing.assert_array_equal(n, ref_n)
        np.testing.assert_allclose(score, ref_score, rtol=1e-12, atol=1e-9)
        assert score.dtype == np.float64 and n.dtype == np.int64
        assert 0 < n.min() < n.max() <= 96 * sum(i is not None for i in images)


def _contrast_in_kernel_order(phi, p_WP, points_B, segments_B, cameras, images, config):
    """`contrast` written plainly, with the kernel's float operations in the kernel's order.

    numpy over the particles, loops over (camera, segment, sample); each evaluation point is
    bounds-checked on its own and read from the 2-D image. IEEE float64 +, -, *, /, sqrt and
    floor are exact operations, so this agrees with the kernel to the bit whatever its loop
    structure, as long as no sum is reassociated and no a * b + c fused.
    """
    phi = np.asarray(phi, float)
    M, b = _camera_matrices(cameras, np.asarray(p_WP, float))
    cx, sx, cy, sy, cz, sz = (np.array([f(a) for a in phi[:, axis]])
                              for axis in range(3) for f in (math.cos, math.sin))
    R = [cy * cz, -cy * sz, sy,
         cx * sz + sx * sy * cz, cx * cz - sx * sy * sz, -sx * cy,
         sx * sz - cx * sy * cz, sx * cz + cx * sy * sz, cx * cy]
    lam, cap, sides = config.lambda_px, config.contrast_cap, config.sides
    total, count = np.zeros(len(phi)), np.zeros(len(phi), np.int64)
    for c, image in enumerate(images):
        if image is None:
            continue
        H, W = image.shape
        A = [M[c, r, 0] * R[k] + M[c, r, 1] * R[3 + k] + M[c, r, 2] * R[6 + k]
             for r in range(3) for k in range(3)]

        def project(x, c=c, A=A):
            return [A[3 * r] * x[0] + A[3 * r + 1] * x[1] + A[3 * r + 2] * x[2] + b[c, r]
                    for r in range(3)]

        def read(u, v, ok, image=image, H=H, W=W):
            x = np.minimum(np.floor(u), W - 2.0)
            y = np.minimum(np.floor(v), H - 2.0)
            fx, fy = u - x, v - y
            xi, yi = np.where(ok, x, 0).astype(int), np.where(ok, y, 0).astype(int)
            a, b_, c_, d = (image[yi + dy, xi + dx].astype(float) for dy in (0, 1)
                            for dx in (0, 1))
            top = (1.0 - fx) * a + fx * b_
            return top + fy * ((1.0 - fx) * c_ + fx * d - top)

        with np.errstate(all="ignore"):  # particles behind the camera or seen end-on
            for g in range(len(segments_B)):
                hp, hq = project(segments_B[g, 0]), project(segments_B[g, 1])
                la = hq[1] * hp[2] - hq[2] * hp[1]
                lb = hq[2] * hp[0] - hq[0] * hp[2]
                norm2 = la * la + lb * lb
                scale = np.where(norm2 > 0.0, lam / np.sqrt(norm2), 0.0)
                nu, nv = la * scale, lb * scale
                for x in points_B[g]:
                    h = project(x)
                    w = np.where(h[2] > 0.0, 1.0 / h[2], 0.0)
                    u, v = h[0] * w, h[1] * w
                    points = [(u, v), (u + nu, v + nv), (u - nu, v - nv)][:sides + 1]
                    ok = (h[2] > 0.0) & (norm2 > 0.0)
                    for pu, pv in points:
                        ok &= (pu >= 0.0) & (pu <= W - 1.0) & (pv >= 0.0) & (pv <= H - 1.0)
                    centre = read(u, v, ok)
                    term = 0.0
                    for pu, pv in points[1:]:
                        term = term + np.minimum((centre - read(pu, pv, ok)) ** 2, cap)
                    total += np.where(ok, term, 0.0)
                    count += ok
    return np.where(count > 0, total / (sides * np.maximum(count, 1)), 0.0), count


def _near_and_far(station, rng, near: int, far: int) -> tuple[np.ndarray, list[np.ndarray]]:
    """Particles near the truth (as the filter's cloud) and far off (samples leave the image),
    and both cameras' images of the truth."""
    phi_true = np.radians([3.0, -2.0, 4.0])
    drawn = [_draw(station, phi_true, rng, c) for c in range(2)]
    return np.concatenate([phi_true + rng.normal(0.0, 0.01, (near, 3)),
                           phi_true + rng.normal(0.0, 0.5, (far, 3))]), drawn


@pytest.mark.parametrize("parallel", [False, True])
def test_kernel_is_bitwise_the_plain_computation(station, parallel):
    """The kernel's blocks, scratch rows and packed cells change nothing, to the bit."""
    cameras, segments_B, points_B, p_WP = station
    rng = np.random.default_rng(11)
    phi, drawn = _near_and_far(station, rng, 70, 70)
    small = [PinholeCamera(intrinsics(300.0, 280.0, 40.0, 30.0), cameras[c].R_CW,
                           cameras[c].t_CW, 81, 61) for c in range(2)]
    tiny = [rng.integers(0, 256, (61, 81), dtype=np.uint8) for _ in range(2)]
    cases = [(cameras, drawn), (cameras, [drawn[0], None]), (cameras, [None, drawn[1]]),
             (small, tiny), (small[:1], tiny[:1])]
    configs = [ObservationConfig(parallel=parallel), ObservationConfig(sides=1, parallel=parallel),
               ObservationConfig(contrast_cap_grey=np.inf, lambda_px=3.5, parallel=parallel)]
    for (cams, images), config in itertools.product(cases, configs):
        score, n = contrast(phi, p_WP, points_B, segments_B, cams, images, config)
        ref_score, ref_n = _contrast_in_kernel_order(phi, p_WP, points_B, segments_B, cams,
                                                     images, config)
        assert 0 < n.max() and n.min() < n.max()  # some samples used, some not
        assert np.array_equal(n, ref_n)
        assert np.array_equal(score, ref_score), np.abs(score - ref_score).max()


@pytest.mark.parametrize("parallel", [False, True])
def test_each_cameras_own_contrast_is_the_contrast_of_its_image_alone_to_the_bit(station,
                                                                                  parallel):
    """contrast_by_camera's rows, made in the pass over all images, are what a call with one
    image gives (the estimator's camera health reuses them), at any position in a block."""
    cameras, segments_B, _, p_WP = station
    phi, drawn = _near_and_far(station, np.random.default_rng(12), 150, 30)
    for config in (ObservationConfig(parallel=parallel), ObservationConfig(sides=1,
                                                                           parallel=parallel)):
        model = ObservationModel(segments_B, p_WP, cameras, config)
        for images in (drawn, [drawn[0], None], [None, drawn[1]], [None, None]):
            score, n, own, seen = model.contrast_by_camera(phi, images)
            expected = model.contrast(phi, images)
            assert np.array_equal(score, expected[0]) and np.array_equal(n, expected[1])
            for c in range(2):
                alone = [image if i == c else None for i, image in enumerate(images)]
                for rows in (slice(None), slice(7, 8), slice(3, None, 7)):  # blocks shifted
                    ref_score, ref_n = model.contrast(phi[rows], alone)
                    assert np.array_equal(own[c, rows], ref_score)
                    assert np.array_equal(seen[c, rows], ref_n)
                assert (images[c] is None) == (seen[c].max() == 0)


def test_samples_outside_the_image_or_behind_the_camera_are_skipped(station):
    cameras, segments_B, points_B, p_WP = station
    images = [np.full((c.height, c.width), 100, np.uint8) for c in cameras]
    phi = np.zeros((3, 3))
    # 5 m above the pivot the whole model is above both images.
    score, n = contrast(phi, p_WP + [0, 0, 5.0], points_B, segments_B, cameras, images)
    np.testing.assert_array_equal(n, 0)
    np.testing.assert_array_equal(score, 0.0)
    # 3 m behind camera 0 on its optical axis: dividing by the negative depth would put the
    # model near the principal point, inside the image.
    R_WC, p_WC = cameras[0].X_WC
    behind = p_WC - 3.0 * R_WC[:, 2] + [0.0, 0.0, 0.6]
    assert np.all(cameras[0].to_camera(behind + points_B.reshape(-1, 3))[:, 2] < 0)
    score, n = contrast(phi, behind, points_B, segments_B, cameras, [images[0], None])
    np.testing.assert_array_equal(n, 0)
    np.testing.assert_array_equal(score, 0.0)
    assert log_likelihood(score, n).tolist() == [0.0, 0.0, 0.0]


def test_symmetric_ghost_is_half_height_and_one_sided_is_full(station):
    # One vertical bar segment 2 m in front of a camera looking along W z. Its image is the
    # column u = 199.5, normal n = (1, 0). We slide the model by delta px across the bar.
    camera = PinholeCamera(intrinsics(1000.0, 1000.0, 199.5, 99.5), np.eye(3), np.zeros(3),
                           400, 200)
    segment = np.array([[[0.0, -0.05, 0.0], [0.0, 0.05, 0.0]]])
    image = np.full((200, 400), BACKGROUND, np.uint8)
    cv2.line(image, (199 * 16 + 8, 40 * 16), (199 * 16 + 8, 160 * 16), BAR, 4, cv2.LINE_AA,
             shift=4)
    image = _noisy(image, np.random.default_rng(1))
    delta = np.arange(-10.0, 10.01, 0.25)
    profiles = {}
    for sides in (1, 2):
        config = ObservationConfig(sides=sides, contrast_cap_grey=np.inf)
        profiles[sides] = np.array([
            contrast(np.zeros((1, 3)), [d * 2.0 / 1000.0, 0.0, 2.0], sample_points(segment, 8),
                     segment, [camera], [image], config)[0][0] for d in delta])
    for sides, profile in profiles.items():
        peak = profile[np.abs(delta) <= 1.5].max()  # the bar's flat core
        off = np.abs(delta) >= 3.5
        ghost = profile[off].max()
        # The ghost plateau is as wide as the bar's flat core: +-1.5 px around -+lambda.
        ghost_at = delta[off][np.argmax(profile[off])]
        if sides == 1:  # I(p) - I(p + lambda n): p off the bar, p + lambda n on it
            assert ghost > 0.9 * peak
            assert ghost_at == pytest.approx(-5.0, abs=2.0)
        else:
            assert np.abs(delta[np.argmax(profile)]) <= 1.5
            assert 0.35 * peak < ghost < 0.6 * peak
            assert abs(ghost_at) == pytest.approx(5.0, abs=2.0)


def _grid(phi_true):
    return phi_true + STEPS[GRID_INDEX]


def _check_peak(station, phi_true, score, camera_indices=(0, 1), plateau_px=1.5):
    """The best grid pose is within the bars' flat core (< plateau_px RMS from the truth); every
    pose further away scores below the truth.

    Eq. 29 is flat while every sample stays on the flat core of its bar: there the maximum is
    decided by noise and by samples whose p +- lambda n fall on a neighbouring bar (the hooks).
    With the product's blur the best grid pose is at most 0.7 px from the truth (0.5 deg off in
    yaw, the weakly seen axis), so the test does not ask for the exact maximum.
    Returns the margin of the truth over the poses outside the core.
    """
    grid = _grid(phi_true)
    distance = np.array([_rms_px(station, g, phi_true, camera_indices) for g in grid])
    best = int(np.argmax(score))
    assert distance[best] < plateau_px, (distance[best], GRID_INDEX[best])
    far = distance >= plateau_px
    assert far.sum() > 50  # the grid does test something
    return score[TRUTH] - score[far].max()


@pytest.mark.parametrize("phi_deg", [[3.0, -2.0, 4.0], [-6.0, 4.0, -10.0], [0.0, 0.0, 0.0]])
def test_score_peaks_at_the_true_pose(station, phi_deg):
    phi_true = np.radians(phi_deg)
    rng = np.random.default_rng(3)
    images = [_draw(station, phi_true, rng, c) for c in range(2)]
    score, n = _score(station, _grid(phi_true), images)
    assert np.all(n == 192)
    # Beyond the core the truth wins by many e-folds of the likelihood (about 10 with the
    # product's blur and T); inside it the best pose beats the truth by less than one.
    assert _check_peak(station, phi_true, score) > 5 * T
    assert score[TRUTH] > score.max() - T


@pytest.mark.parametrize("phi_deg", [[3.0, -2.0, 4.0], [-6.0, 4.0, -10.0]])
@pytest.mark.parametrize("half", ["right", "lower"])
def test_half_occluded_trolley_still_peaks_at_the_truth(station, phi_deg, half):
    cameras, segments_B, _, p_WP = station
    phi_true = np.radians(phi_deg)
    rng = np.random.default_rng(4)
    images = [_draw(station, phi_true, rng, c) for c in range(2)]
    uv = cameras[0].project(segments_in_world(rotation_xyz(phi_true), p_WP, segments_B))
    (u0, v0), (u1, v1) = uv.reshape(-1, 2).min(0).astype(int), uv.reshape(-1, 2).max(0).astype(int)
    occluded = images[0].copy()
    if half == "right":  # a robot-grey block over half of the trolley
        occluded[v0 - 10:v1 + 10, (u0 + u1) // 2:u1 + 10] = 90
    else:
        occluded[(v0 + v1) // 2:v1 + 10, u0 - 10:u1 + 10] = 90
    occluded = _noisy(occluded, rng)
    score, n = _score(station, _grid(phi_true), [occluded, images[1]])
    assert np.all(n == 192)  # the occluded samples are still inside the image
    assert _check_peak(station, phi_true, score, plateau_px=2.0) > 0.25 * T


@pytest.mark.parametrize("camera", [0, 1])
def test_one_camera_alone_peaks_at_the_truth(station, camera):
    phi_true = np.radians([3.0, -2.0, 4.0])
    rng = np.random.default_rng(5)
    images = [_draw(station, phi_true, rng, c) for c in range(2)]
    images[1 - camera] = None
    score, n = _score(station, _grid(phi_true), images)
    assert np.all(n == 96)
    assert _check_peak(station, phi_true, score, camera_indices=(camera,)) > T


def test_all_images_dropped_give_an_uninformative_frame(station):
    cameras, segments_B, _, p_WP = station
    phi = np.random.default_rng(0).normal(0.0, 0.1, (50, 3))
    score, n = _score(station, phi, [None, None])
    assert np.all(score == 0.0) and np.all(n == 0)
    np.testing.assert_array_equal(log_likelihood(score, n), np.zeros(50))
    model = ObservationModel(segments_B, p_WP, cameras)
    np.testing.assert_array_equal(model.log_likelihood(phi, [None, None]), np.zeros(50))


def test_log_likelihood_is_the_tempered_score():
    config = ObservationConfig(temperature=200.0, min_visible_fraction=0.25)
    score = np.array([1000.0, 1200.0, 1000.0, 1000.0, 0.0])
    n = np.array([192, 192, 96, 24, 0])
    ll = log_likelihood(score, n, config)
    assert ll[1] - ll[0] == pytest.approx(1.0)  # a score difference of T is one e-fold
    assert ll[2] == ll[0]  # the mean is not penalised for partial visibility ...
    assert ll[3] == pytest.approx(ll[0] * 24 / 48)  # ... until below 25 % of the best particle
    assert ll[4] == 0.0


def test_one_pixel_of_misalignment_costs_about_one_e_fold(station):
    """The product temperature's rationale (module docstring), on the drawn scene."""
    phi_true = np.radians([3.0, -2.0, 4.0])
    rng = np.random.default_rng(6)
    images = [_draw(station, phi_true, rng, c) for c in range(2)]
    directions = rng.normal(size=(40, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    px_per_rad = np.array([_rms_px(station, phi_true + 1e-3 * d, phi_true) / 1e-3
                           for d in directions])
    s0, n0 = _score(station, phi_true[None], images)
    change = {}
    for px in (0.5, 1.0, 3.0, 5.0):
        score, n = _score(station, phi_true + directions * (px / px_per_rad)[:, None], images)
        change[px] = np.median(log_likelihood(score, n) - log_likelihood(s0, n0)[0])
    # Measured with the product's blur 3 and T = 100: +0.05 / -3.4 / -34 / -54.
    assert abs(change[0.5]) < 0.5  # the plateau of the bar's core
    assert -5.0 < change[1.0] < -2.0
    assert -45.0 < change[3.0] < -25.0
    assert change[5.0] < -40.0
    # Image noise moves the weights far less.
    again = _score(station, phi_true[None], [_draw(station, phi_true, rng, c) for c in range(2)])
    assert abs(again[0][0] - s0[0]) / T < 0.1


def test_observation_model_matches_contrast_and_takes_read_only_or_strided_images(station):
    cameras, segments_B, points_B, p_WP = station
    rng = np.random.default_rng(8)
    images = [_draw(station, np.zeros(3), rng, c) for c in range(2)]
    phi = rng.normal(0.0, 0.05, (70, 3))
    expected = contrast(phi, p_WP, points_B, segments_B, cameras, images)
    images[0].flags.writeable = False  # as delivered by CameraFrame
    padded = np.zeros((768, 2048), np.uint8)
    padded[:, ::2] = images[1]
    model = ObservationModel(segments_B, p_WP, cameras)
    model.warm_up()
    for got in (model.contrast(phi, [images[0], padded[:, ::2]]),
                contrast(phi, p_WP, points_B, segments_B, cameras, [images[0], padded[:, ::2]])):
        np.testing.assert_array_equal(got[0], expected[0])
        np.testing.assert_array_equal(got[1], expected[1])
    np.testing.assert_array_equal(model.log_likelihood(phi, images),
                                  log_likelihood(*expected))


@pytest.mark.parametrize("change, match", [
    (dict(phi=np.zeros((4, 2))), "phi"),
    (dict(phi=np.full((4, 3), np.nan)), "phi"),
    (dict(p_WP=np.zeros(2)), "p_WP"),
    (dict(points_B=np.zeros((11, 8, 3))), "points_B"),
    (dict(segments_B=np.zeros((12, 3, 3))), "segments_B"),
    (dict(cameras=["not a camera", None]), r"cameras\[0\]"),
    (dict(images=[None]), "one entry per camera"),
    (dict(images=[None, np.zeros((768, 1023), np.uint8)]), r"images\[1\]"),
    (dict(images=[np.zeros((768, 1024)), None]), r"images\[0\].*float64"),
    (dict(images=[np.zeros((768, 1024, 3), np.uint8), None]), r"images\[0\]"),
    (dict(images=["frame", None]), r"images\[0\]"),
])
def test_bad_input_is_rejected_naming_the_argument(station, change, match):
    cameras, segments_B, points_B, p_WP = station
    args = dict(phi=np.zeros((4, 3)), p_WP=p_WP, points_B=points_B, segments_B=segments_B,
                cameras=cameras, images=[None, None])
    args.update(change)
    with pytest.raises(ValueError, match=match):
        contrast(**args)


def test_bad_configuration_and_log_likelihood_input_are_rejected():
    for kwargs, match in [(dict(sides=3), "sides"), (dict(lambda_px=0.0), "lambda_px"),
                          (dict(samples_per_segment=0), "samples_per_segment"),
                          (dict(contrast_cap_grey=0.0), "contrast_cap_grey"),
                          (dict(temperature=-1.0), "temperature"),
                          (dict(min_visible_fraction=2.0), "min_visible_fraction")]:
        with pytest.raises(ValueError, match=match):
            ObservationConfig(**kwargs)
    with pytest.raises(ValueError, match="n_visible"):
        log_likelihood(np.zeros(3), np.zeros(4, int))
    with pytest.raises(ValueError, match="score"):
        log_likelihood(np.zeros((3, 1)), np.zeros((3, 1), int))
    with pytest.raises(ValueError, match="samples_per_segment"):
        sample_points(np.zeros((2, 2, 3)), 2.5)


def test_blur_makes_the_bar_profile_peaked_and_is_validated():
    from drake_swing.estimation.observation import ObservationConfig, ObservationModel
    from drake_swing.math.trolley import load_geometry
    from drake_swing.scenario import load_scenario
    from drake_swing.stations.cameras import camera_model

    with pytest.raises(ValueError, match="blur_px"):
        ObservationConfig(blur_px=4)
    scenario = load_scenario()
    cameras = [camera_model(c) for c in scenario.cameras]
    model = ObservationModel(load_geometry().segments_B, scenario.trolley.p_WP, cameras,
                             ObservationConfig(blur_px=5))
    image = np.full((768, 1024), 200, np.uint8)
    image[:, 500:504] = 40  # a 4 px bar: flat-bottomed
    blurred, missing = model.prepare([image, None])
    assert missing is None
    row = blurred[300].astype(int)
    # The blurred dip has a single minimum between the bar's two centre columns.
    assert row[501] == row[502] == row.min()
    assert row[500] > row[501] and row[503] > row[502] and row[499] > row[500]
    assert model.prepare([image, None])[0] is not image
    unblurred = ObservationModel(load_geometry().segments_B, scenario.trolley.p_WP, cameras,
                                 ObservationConfig(blur_px=0))
    assert unblurred.prepare([image, None])[0] is image
    # The product blurs (estimator.observation.blur_px = 3 by default).
    assert ObservationConfig().blur_px == 3
