"""The raster renderer (drake_swing.stations.scene_renderer) held to VTK, the reference.

Silhouettes (IoU) and grey levels against RenderEngineVtk's images of the same scene, bar
centres against the pinhole projection of the segment model (as tests/test_simulated_world.py
holds VTK), the estimator's accuracy on both renderers, and the polytope maths alone.
"""

import cv2
import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Sphere

from drake_swing.math.euler import rotation_xyz
from drake_swing.math.pinhole import segments_in_world
from drake_swing.scenario import ScenarioError, load_scenario
from drake_swing.stations.scene_renderer import (
    AA_GROWTH_PX,
    SAMPLE_GROWTH_PX,
    SHIFT,
    _inset_each,
    _pairwise_sum,
    box_polytope,
    clip_near,
    cylinder_polytope,
    inset_polygons,
    shape_polytopes,
    sphere_polytope,
)
from drake_swing.stations.simulated_world import build_world
from drake_swing.systems.camera_source import to_grey
from drake_swing.testing import bar_offsets as measure

# --- the maths, no rendering ------------------------------------------------------------------


@pytest.mark.parametrize("poly", [box_polytope([0.1, 0.2, 0.3]), cylinder_polytope(0.05, 0.2),
                                  sphere_polytope(0.07)], ids=["box", "cylinder", "sphere"])
def test_polytopes_are_convex_with_planar_outward_faces(poly):
    centre = poly.vertices.mean(axis=0)
    for face, n in zip(poly.faces, poly.normals, strict=True):
        p = poly.vertices[face]
        d = (p - p[0]) @ n
        assert np.allclose(d, 0.0, atol=1e-12), "face not planar"
        assert (p[0] - centre) @ n > 0, "normal points inwards"
        # Every vertex lies on the inner side of every face plane: convex.
        assert np.all((poly.vertices - p[0]) @ n <= 1e-12)
    assert np.allclose(np.linalg.norm(poly.normals, axis=1), 1.0)


def test_tessellated_circles_straddle_the_true_radius():
    # Vertices outside, edge middles inside, by the same fraction (module docstring).
    r, n = 0.06, 24
    poly = cylinder_polytope(r, 0.1, n)
    rho = np.linalg.norm(poly.vertices[:, :2], axis=1)
    inner = rho[0] * np.cos(np.pi / n)
    assert rho[0] > r > inner
    assert np.isclose(rho[0] / r, r / inner)


def test_every_shape_of_the_models_has_a_polytope():
    for shape in (Box(1, 2, 3), Cylinder(0.1, 0.5), Sphere(0.2), Ellipsoid(0.1, 0.2, 0.3),
                  Capsule(0.1, 0.4)):
        assert shape_polytopes(shape), shape


def test_near_plane_clipping_keeps_the_part_in_front():
    square = np.array([[-1, -1, -0.5], [1, -1, -0.5], [1, 1, 1.5], [-1, 1, 1.5]], float)
    clipped = clip_near(square, 0.5)
    assert np.all(clipped[:, 2] >= 0.5 - 1e-12)
    assert len(clipped) == 4 and np.isclose(clipped[:, 1].min(), 0.0)


def test_opencv_fills_grow_as_the_strokes_assume():
    # AA_GROWTH_PX, SAMPLE_GROWTH_PX: what the renderer corrects for, on a 4 px wide strip at
    # several sub-pixel phases (a different OpenCV might fill differently).
    for x0 in np.arange(10.0625, 11.0, 0.125):  # (no ties: a centre on the edge may go either way)
        strip = np.array([[x0, 5.3], [x0 + 4.0, 5.3], [x0 + 4.0, 35.3], [x0, 35.3]])
        aa = np.zeros((40, 30), np.uint8)
        cv2.fillConvexPoly(aa, np.round(strip * 256).astype(np.int32), 255, cv2.LINE_AA, SHIFT)
        assert np.isclose(aa[20].sum() / 255, 4.0 + 2 * AA_GROWTH_PX, atol=0.08)
        sampled = np.zeros((40, 30), np.uint8)
        cv2.fillConvexPoly(sampled, np.round(strip * 256).astype(np.int32), 1, cv2.LINE_8,
                           SHIFT)
        centres = np.flatnonzero(sampled[20])
        inside = np.flatnonzero(np.abs(np.arange(30) - (x0 + 2.0)) <= 2.0 + SAMPLE_GROWTH_PX)
        assert np.array_equal(centres, inside), x0


def test_inset_moves_every_edge_in_by_d():
    square = np.array([[[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]]])
    moved, ok = inset_polygons(square, 0.5)
    assert ok[0] and np.allclose(moved[0], [[0.5, 0.5], [3.5, 0.5], [3.5, 3.5], [0.5, 3.5]])
    moved, ok = inset_polygons(square[:, ::-1], 0.5)  # either winding
    assert ok[0] and np.allclose(np.sort(moved[0], axis=0), [[0.5, 0.5], [0.5, 0.5],
                                                             [3.5, 3.5], [3.5, 3.5]])
    _, ok = inset_polygons(square, 2.5)  # narrower than 2 d: turned inside out
    assert not ok[0]


def test_insets_of_polygons_of_any_sizes_in_one_pass_equal_each_alone():
    # The renderer insets every body's silhouette (hulls of 3 to ~50 vertices) in one compiled
    # pass over the polygons end to end; each must come out as it would alone.
    rng = np.random.default_rng(0)
    polygons = []
    for k in (3, 4, 7, 24, 48):
        a, r = np.sort(rng.uniform(0.0, 2 * np.pi, k)), rng.uniform(5.0, 50.0)
        polygons.append(np.column_stack([100 + r * np.cos(a), 80 + 0.6 * r * np.sin(a)]))
    polygons.insert(2, np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]))  # too narrow
    together = _inset_each(polygons, AA_GROWTH_PX)
    assert [got is None for got in together] == [False, False, True, False, False, False]
    for P, got in zip(polygons, together, strict=True):
        moved, ok = inset_polygons(P[None], AA_GROWTH_PX)
        assert ok[0] == (got is not None)
        if got is not None:
            assert np.array_equal(got, np.round(moved[0] * (1 << SHIFT)).astype(np.int32))
    assert _inset_each([], AA_GROWTH_PX) == []


def test_compiled_sums_are_numpys():
    # The stroke kernel weighs a body's outline colour by its faces' areas; summed in numpy's
    # order, the colours handed to OpenCV are those numpy's form gave, bit for bit.
    rng = np.random.default_rng(1)
    for k in [*range(40), 127, 128, 129, 300, 1000]:
        terms = rng.standard_normal(k + 3) * 10.0 ** rng.integers(-8, 8, k + 3)
        assert _pairwise_sum(terms, 3, k) == np.sum(terms[3:]), k


def _box_scene(renderer: str, p_CB: tuple[float, float, float] = (0.0, 0.0, 2.0),
               size: float = 0.2):
    """A red cube (`size` m) at p_CB in front of a 64 x 48 camera (fx = 50), from either
    renderer."""
    from pydrake.geometry import (
        ClippingRange,
        ColorRenderCamera,
        DepthRange,
        DepthRenderCamera,
        GeometryInstance,
        MakeRenderEngineVtk,
        PerceptionProperties,
        RenderCameraCore,
        RenderEngineVtkParams,
        RenderLabel,
        Rgba,
        SceneGraph,
    )
    from pydrake.math import RigidTransform
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.sensors import CameraInfo, RgbdSensor

    from drake_swing.stations.scene_renderer import RasterCamera

    builder = DiagramBuilder()
    scene_graph = builder.AddSystem(SceneGraph())
    if renderer == "vtk":
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
    source = scene_graph.RegisterSource("test")
    box = GeometryInstance(RigidTransform(list(p_CB)), Box(size, size, size), "box")
    properties = PerceptionProperties()
    properties.AddProperty("phong", "diffuse", Rgba(1.0, 0.0, 0.0, 1.0))
    properties.AddProperty("label", "id", RenderLabel(7))
    box.set_perception_properties(properties)
    scene_graph.RegisterAnchoredGeometry(source, box)
    # CameraInfo's principal point as the station passes it (OpenCV's + 1/2, module docstring).
    core = RenderCameraCore(renderer, CameraInfo(64, 48, 50.0, 50.0, 32.0, 24.0),
                            ClippingRange(0.05, 20.0), RigidTransform())
    camera_type = RasterCamera if renderer == "raster" else RgbdSensor
    camera = builder.AddSystem(camera_type(scene_graph.world_frame_id(), RigidTransform(),
                                           ColorRenderCamera(core, False),
                                           DepthRenderCamera(core, DepthRange(0.1, 10.0))))
    builder.Connect(scene_graph.get_query_output_port(), camera.query_object_input_port())
    diagram = builder.Build()
    context = camera.GetMyContextFromRoot(diagram.CreateDefaultContext())
    return (camera.color_image_output_port().Eval(context).data,
            camera.depth_image_32F_output_port().Eval(context).data[..., 0],
            camera.label_image_output_port().Eval(context).data[..., 0])


@pytest.mark.slow  # renders (a small image, with both renderers)
def test_raster_camera_draws_colour_depth_and_label_as_vtk_does():
    vtk, raster = _box_scene("vtk"), _box_scene("raster")
    # The front face, 0.2 m at 1.9 m: 50 * 0.2 / 1.9 = 5.26 px wide, centred on the optical
    # axis at OpenCV (31.5, 23.5).
    red = raster[0][..., 0].astype(float) / 255
    assert np.isclose(red.sum(axis=1).max(), 50 * 0.2 / 1.9, atol=0.05)
    ys, xs = np.mgrid[:48, :64]
    assert np.isclose((red * xs).sum() / red.sum(), 31.5, atol=0.01)
    assert np.isclose((red * ys).sum() / red.sum(), 23.5, atol=0.01)
    # Depth and label point-sampled, as VTK's: the same pixels, the same values.
    (_, depth_v, label_v), (_, depth_r, label_r) = vtk, raster
    np.testing.assert_array_equal(label_r, label_v)
    assert set(np.unique(label_r)) == {7, label_v[0, 0]}
    np.testing.assert_array_equal(np.isinf(depth_r), np.isinf(depth_v))
    finite = np.isfinite(depth_v)
    np.testing.assert_allclose(depth_r[finite], depth_v[finite], atol=1e-4)


@pytest.mark.slow  # renders (a small image, with both renderers)
def test_a_body_through_the_near_plane_is_clipped_to_it():
    # A 1 m cube around the optical centre (z from -0.3 to 0.7 m).
    vtk, raster = _box_scene("vtk", (0.0, 0.0, 0.2), 1.0), _box_scene("raster", (0.0, 0.0, 0.2),
                                                                      1.0)
    (_, depth_v, _), (_, depth_r, _) = vtk, raster
    # Inside a body all its faces face away: the raster culls them and sees through, where VTK
    # draws the inner walls (module docstring).
    assert np.all(np.isinf(depth_r)) and np.all(np.isfinite(depth_v))
    # A cube beside the camera, from z = -0.2 to 0.6 m: the near plane cuts its face towards
    # the camera (x = 0.1 m), which fills the right of the image.
    vtk, raster = _box_scene("vtk", (0.5, 0.0, 0.2), 0.8), _box_scene("raster", (0.5, 0.0, 0.2),
                                                                      0.8)
    finite_v, finite_r = np.isfinite(vtk[1]), np.isfinite(raster[1])
    assert finite_r.sum() > 0
    assert (finite_v & finite_r).sum() / (finite_v | finite_r).sum() > 0.95
    both = finite_v & finite_r
    np.testing.assert_allclose(raster[1][both], vtk[1][both], rtol=1e-3, atol=1e-3)


def test_an_unknown_renderer_names_the_key():
    with pytest.raises(ScenarioError, match=r"^scenario key simulation.renderer = 'opengl': "
                                            r"must be one of vtk, raster$"):
        load_scenario(scenario_text="{simulation: {renderer: opengl}}")


# --- against VTK -------------------------------------------------------------------------------

slow = pytest.mark.slow  # renders the station's cameras

# Robot far away so nothing occludes the trolley; no image noise.
FAR_ROBOT = "robot: {p_WR: [4.0, 4.0, 0.5]}\ncamera_timing: {noise_std: 0.0}\n"


def _render(renderer: str, overlay: str = "", phi_deg=(3.0, -2.0, 4.0), load: str = "null"
            ) -> tuple[dict[str, np.ndarray], object, object]:
    scenario = load_scenario(scenario_text=f"""
simulation: {{renderer: {renderer}}}
camera_timing: {{noise_std: 0.0}}
trolley: {{initial_angles_deg: {list(phi_deg)}, load: {load}}}
{overlay}""")
    world = build_world(scenario)
    context = world.diagram.CreateDefaultContext()
    world.set_initial_conditions(context, scenario)
    images = {}
    for config in scenario.cameras:
        sensor = world.diagram.GetSubsystemByName(config.name)
        images[config.name] = sensor.color_image_output_port().Eval(
            sensor.GetMyContextFromRoot(context)).data[..., :3].copy()
    return images, world, scenario


def _bar_offsets(renderer: str, phi_true_deg, phi_model_deg) -> dict[str, np.ndarray]:
    """Per camera, the silhouette centre of each bar sample minus the projection of the segment
    model posed at phi_model, along the bar's image normal (px); NaN where unseen."""
    images, world, scenario = _render(renderer, FAR_ROBOT, phi_true_deg)
    segments_W = segments_in_world(rotation_xyz(np.radians(phi_model_deg)),
                                   scenario.trolley.p_WP, world.geometry.segments_B)
    result = {}
    for name, rgb in images.items():
        grey = to_grey(np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)]))
        result[name] = measure.bar_offsets(grey, world.cameras[name], segments_W,
                                           np.linspace(0.1, 0.9, 17))
    return result


@pytest.fixture(scope="module")
def bar_offsets() -> dict[str, dict[str, np.ndarray]]:
    phi = (3.0, -2.0, 4.0)
    return {r: _bar_offsets(r, phi, phi) for r in ("vtk", "raster")}


@slow
def test_raster_bar_centres_lie_on_the_projection(bar_offsets):
    for name, offsets in bar_offsets["raster"].items():
        seen = offsets[np.isfinite(offsets)]
        assert seen.size >= 80, f"{name}: too few bar samples ({seen.size})"
        print(f"raster {name}: {seen.size} samples, mean {seen.mean():+.3f} px, 90 % within "
              f"{np.percentile(np.abs(seen), 90):.3f} px, max |offset| {np.abs(seen).max():.3f} px")
        # On average on the projection, 90 % of the samples within 0.12 px (measured: 0.11 /
        # 0.08 px); single samples where a bar's side is seen edge-on (under a pixel wide, it
        # takes the bar's mean shade) up to 0.4 px, as VTK's own reach 0.57 px.
        assert abs(seen.mean()) < 0.03, f"{name}: mean offset {seen.mean():+.3f} px"
        p90 = np.percentile(np.abs(seen), 90)
        assert p90 < 0.12, f"{name}: 90 % within {p90:.3f} px"
        assert np.abs(seen).max() < 0.5, f"{name}: {np.abs(seen).max():.3f} px"


@slow
def test_raster_and_vtk_bar_centres_agree(bar_offsets):
    for name in bar_offsets["vtk"]:
        vtk, raster = bar_offsets["vtk"][name], bar_offsets["raster"][name]
        both = np.isfinite(vtk) & np.isfinite(raster)
        assert both.sum() >= 80, f"{name}: too few common samples ({both.sum()})"
        d = raster[both] - vtk[both]
        print(f"{name}: raster - vtk over {both.sum()} samples: mean {d.mean():+.3f} px, "
              f"VTK mean {vtk[both].mean():+.3f}, max |vtk| {np.abs(vtk[both]).max():.3f} px")
        # VTK samples without anti-aliasing (its centres are off by up to 0.5 px one by one);
        # on average over the bars the two agree.
        assert abs(d.mean()) < 0.1, f"{name}: mean difference {d.mean():+.3f} px"


@slow
def test_raster_sees_a_half_degree_error():
    for name, offsets in _bar_offsets("raster", (3.0, -2.0, 4.0), (3.5, -2.0, 4.0)).items():
        seen = offsets[np.isfinite(offsets)]
        assert np.abs(seen).max() > 1.5, f"{name}: {np.abs(seen).max():.2f} px"


def _mask(rgb: np.ndarray, background: np.ndarray) -> np.ndarray:
    """Pixels more than half covered by geometry: nearer the geometry's colour than the
    background's (40 grey levels is under half the contrast of every object here)."""
    return np.abs(rgb.astype(float) - background).max(axis=-1) > 40


@slow
@pytest.mark.parametrize("phi_deg", [(3.0, -2.0, 4.0), (-6.0, 5.0, -10.0)])
def test_silhouettes_and_grey_levels_match_vtk(phi_deg):
    # The whole scene: trolley, load, robot, gripper, tube, pedestal.
    load = "{mass_kg: 3.0, p_BL: [0.20, 0.0, -0.55]}"
    vtk, _, _ = _render("vtk", "", phi_deg, load)
    raster, _, _ = _render("raster", "", phi_deg, load)
    for name in vtk:
        background = vtk[name][0, 0].astype(float)
        assert np.array_equal(raster[name][0, 0], vtk[name][0, 0]), "background colour"
        a, b = _mask(vtk[name], background), _mask(raster[name], background)
        iou = (a & b).sum() / (a | b).sum()
        # Grey levels away from the edges (where VTK's point sampling and the raster's coverage
        # differ by design).
        inside = cv2.erode((a & b).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        grey_v = vtk[name][inside].astype(float).mean(axis=1)
        grey_r = raster[name][inside].astype(float).mean(axis=1)
        d = grey_r - grey_v
        print(f"{name} phi {phi_deg}: IoU {iou:.4f}, grey raster - vtk inside: mean "
              f"{d.mean():+.2f}, mean |.| {np.abs(d).mean():.2f}, p90 |.| "
              f"{np.percentile(np.abs(d), 90):.1f}")
        # Measured: IoU 0.985-0.993, mean difference -2.0 to -0.3, mean |.| 5.7-6.1, p90 11-12
        # (facets against VTK's interpolated normals on the robot's cylinders).
        assert iou > 0.98, f"{name}: IoU {iou:.4f}"
        assert abs(d.mean()) < 3.0
        assert np.abs(d).mean() < 8.0


# --- the estimator on both renderers ---------------------------------------------------------

ESTIMATOR_SEEDS = (0, 1, 2)
ESTIMATOR_DURATION_S = 6.0


def _estimator_rmse_deg(renderer: str, experiment: str, seed: int) -> np.ndarray:
    """RMSE (deg) of the filter's phi_x, phi_y after its first 2 s, the robot at home."""
    from drake_swing.apps.simulate import EXPERIMENTS
    from drake_swing.testing.estimator_run import run_estimator

    scenario = load_scenario(EXPERIMENTS[experiment], f"""
random_seed: {seed}
simulation: {{renderer: {renderer}}}
estimator: {{model: point_mass, cutoff_s: {ESTIMATOR_DURATION_S}}}""")
    run = run_estimator(scenario, ESTIMATOR_DURATION_S)
    phi_hat = np.array([s.x_hat[:2] for s in run.states])
    true_phi = run.truth_at_frames()[:, :2]
    after = run.t > 2.0
    return np.degrees(np.sqrt(np.mean((phi_hat[after] - true_phi[after]) ** 2, axis=0)))


@slow
@pytest.mark.measurement  # 10 min of a core: `make measure`, not `make test`
@pytest.mark.xfail(strict=True, reason=(
    "measured (3 seeds, 6 s, phi_x / phi_y RMSE after 2 s; eq. 10 cutoff 20, session 18): "
    "moving VTK 0.043-0.049 / 0.028-0.032 deg, raster 0.054-0.057 / 0.019-0.022 deg (gap "
    "0.009 / 0.009 > seed spread 0.006 / 0.005); stationary gap 0.004 / 0.009 > spread 0.002 / "
    "0.008. The raster is the default nonetheless since session 19: the gap is a tenth of the "
    "estimator's 0.1 deg goals, and VTK supersampled 4 x 4 closes most of it (README: Session "
    "19)."))
@pytest.mark.parametrize("experiment", ["moving", "stationary"])
def test_estimator_is_as_accurate_on_both_renderers(experiment):
    # The run-to-run spread is that of the seeds (image noise, frame timing, the filter's
    # draws); the renderers' mean RMSEs must differ by less than it.
    rmse = {r: np.array([_estimator_rmse_deg(r, experiment, seed) for seed in ESTIMATOR_SEEDS])
            for r in ("vtk", "raster")}
    spread = np.maximum(np.ptp(rmse["vtk"], axis=0), np.ptp(rmse["raster"], axis=0))
    gap = np.abs(rmse["raster"].mean(axis=0) - rmse["vtk"].mean(axis=0))
    for r, values in rmse.items():
        print(f"{experiment} {r}: RMSE phi_x, phi_y after 2 s (deg), seeds {ESTIMATOR_SEEDS}: "
              f"{values.round(4).tolist()}")
    print(f"{experiment}: gap of the means {gap.round(4)} deg, seed spread {spread.round(4)} deg")
    # Every run tracks (a diverged run would widen the spread until anything passes) ...
    for r, values in rmse.items():
        assert np.all(values < 0.5), f"{experiment} on {r}: a run lost the trolley: {values}"
    # ... and the renderers' accuracies differ by no more than the runs of one of them do.
    assert np.all(gap <= spread), f"gap {gap} > spread {spread}"
