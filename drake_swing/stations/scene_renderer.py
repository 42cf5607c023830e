"""A renderer made for the station's scene: SceneGraph's primitives by projection and polygon fill.

`RenderEngineVtk` over EGL on a software OpenGL (Mesa llvmpipe) costs 50-70 ms per 1024 x 768
image, most of a closed-loop run's wall time. The scene is a few dozen convex primitives (boxes,
cylinders, spheres; drake_swing/models), so `RasterCamera` draws it the way a pinhole camera
sees it, with OpenCV's polygon fill, in about 3 ms (`benchmarks/bench_render.py`).
`simulation.renderer: raster | vtk` chooses per scenario; this one is the default (the one that
keeps a dry run in real time), VTK the reference (tests/test_scene_renderer.py holds this one to
it).

**Why a camera system and not a RenderEngine.** A Python `pydrake.geometry.RenderEngine`
subclass cannot be given shapes in Drake 1.51: SceneGraph's call of `DoRegisterVisual` copies
its `const Shape&` argument into Python and fails ("return_value_policy = copy, but type is
non-copyable"), so no geometry can ever register with it. `RasterCamera` is instead a LeafSystem
with RgbdSensor's constructor arguments, ports (`geometry_query` in, `color_image`,
`depth_image_32f`, `label_image` out) and port accessors; it reads the perception geometry from
the QueryObject's inspector (once per geometry version) and the frames' poses from the
QueryObject, so the station wires it exactly as it wires an RgbdSensor.

**Shapes as convex polytopes.** Each perception shape becomes a convex polytope in the frame it
is on: a box its 8 corners and 6 faces; a cylinder a prism of `CYLINDER_SIDES` planar side quads
and two caps; a sphere (and an ellipsoid, scaled) a latitude-longitude polytope of planar quads;
a capsule its cylinder and two spheres; a mesh or convex shape its convex hull (a half space is
not drawn; the station has none). An n-gon standing in for a circle of radius r has its
vertices at r / sqrt(cos(pi/n)) and so its edge middles at r sqrt(cos(pi/n)): the outline is
within about r (1 - cos(pi/n)) / 2 of the circle on either side (0.43 % of r at n = 24, 0.14 px
for a 60 mm UR5 link 2 m away).

**Projection.** With X_CW the camera's pose inverted and X_WF the poses of the frames, a vertex
p_F maps to p_C = X_CW X_WF p_F and to pixel coordinates in OpenCV's convention (integers at
pixel centres, that of `drake_swing.math.pinhole` and of cv2's fill)

    u = fx x / z + cx - 1/2,   v = fy y / z + cy - 1/2,

where (cx, cy) is the `CameraInfo` principal point. The half pixel is VTK's convention: Drake
1.51's RenderEngineVtk puts integers at pixel corners, so the station hands both renderers
cx + 1/2, cy + 1/2 (drake_swing.stations.cameras) and both put the optical axis at the
scenario's (cx, cy). A planar convex face in front of the camera projects to a convex polygon;
a face crossing the near plane z = n is first clipped to z >= n in C (Sutherland-Hodgman against
that one plane); a body wholly beyond the far plane or off the image is left out. The silhouette
of a convex body is the union of its front faces and the convex hull of its projected vertices
(for a box, of its 8 corners; for a cylinder, of its two end circles' ellipses).

**Visibility.** A face with outward normal n_C through c_C is a front face when n_C . c_C < 0
(it faces the optical centre); the others are culled (so a camera inside a body sees through
it, where VTK draws its inner walls; no camera of the station is inside anything). Convex
bodies are painted far to near by the distance of their centres from the optical centre (the
painter's algorithm); a convex body's front faces never overlap. The order is exact for bodies
that are apart in depth; where two bodies interpenetrate (a UR5 link's end inside its joint
cylinder) or interleave in depth, the pixels where they overlap can take the wrong body's
colour.

**Sub-pixel edges: area coverage of the outline.** Vertices go to cv2 in 1/2^SHIFT px fixed
point. OpenCV's anti-aliased fill gives the pixels an edge crosses a linear coverage ramp, but
centred `AA_GROWTH_PX` = 0.7 px outside the polygon (a strip w wide fills w + 1.4 px), and its
point-sampled fill sets every pixel whose centre lies within `SAMPLE_GROWTH_PX` = 0.5 px
outside it (both measured, tests/test_scene_renderer.py). So each body is drawn as (`strokes`):

1. its silhouette (the convex hull), every edge moved in by 0.7 px (`inset_polygons`: vertex i
   moves by v with v . n = d for both its edges' inward normals), anti-aliased: each pixel it
   crosses gets the colour in proportion to the area it covers, in the mean colour of the body's
   front faces;
2. each front face point-sampled over it, its outline edges moved in by 0.5 + 0.5 px (only
   whole pixels) and its edges shared with another front face (face adjacency of the polytope)
   by 0.5 px (faces meet there as point-sampled faces do, without a seam or a gap). A face too
   narrow for that (a bar's side seen edge-on) is point-sampled as it is, or, under a pixel,
   left to the silhouette's colour.

The growth is not quite constant (measured on 4 px strips at eight sub-pixel phases): 0.62-0.73
px with the edge's direction, least at 45 deg; and OpenCV fills edges within a few degrees of
horizontal scan line by scan line, so there the coverage steps with the sub-pixel phase (a
horizontal strip's centroid up to 0.15 px off, 0.03 px on average) where a slanted one is within
0.04 px. The station's bars are slanted in both images. An edge moving by 0.1 px thus changes
the grey levels of the pixels it crosses by about 10 % of the contrast: a bar's silhouette
centre follows the projection to about a tenth of a pixel where VTK's point sampling rounds each
row to whole pixels (its samples are up to 0.57 px off; on average over a bar both agree).

**Shading** (Lambert with a headlight, as Drake's VTK default light: one directional light along
the optical axis +z_C, white, intensity 1). A face of diffuse colour d (the `("phong",
"diffuse")` perception property, else `DEFAULT_DIFFUSE`, VTK's default) and camera-frame normal
n_C gets

    rgb = 255 d (ambient + (1 - ambient) max(0, -n_C . z_C)),

flat over the face (VTK interpolates the normals of a cylinder or sphere; the facets step
through the same values). ambient = 0 fits VTK's images of the station (grey levels inside
objects within 6 on average, tests/test_scene_renderer.py). The background is `clear_color`.

**Depth and label images**, for users of those ports: the same painter's order, point-sampled,
writes each front face's index into an index image; depth is z of the face plane
n_C . p = n_C . c_C along each pixel's ray, the label the geometry's ("label", "id") property.
The station reads colour only (its CameraSource), so these are tested for shape, not against
VTK.
"""

from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    Capsule,
    ColorRenderCamera,
    Convex,
    Cylinder,
    DepthRenderCamera,
    Ellipsoid,
    FrameId,
    Mesh,
    QueryObject,
    RenderCameraCore,
    RenderLabel,
    Rgba,
    Role,
    SceneGraphInspector,
    Shape,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, InputPort, LeafSystem, OutputPort
from pydrake.systems.sensors import ImageDepth32F, ImageLabel16I, ImageRgba8U

RENDERER_NAME = "raster"  # simulation.renderer
SHIFT = 8  # fractional bits of the vertex coordinates handed to cv2 (1/256 px)
# How far OpenCV 4's fills reach beyond a polygon's edges (measured: tests/test_scene_renderer.py
# ::test_opencv_fills_grow_as_the_strokes_assume): the anti-aliased fill's coverage ramp is
# centred 0.7 px outside the edge, the point-sampled fill sets every pixel whose centre is
# within 0.5 px outside it.
AA_GROWTH_PX = 0.7
SAMPLE_GROWTH_PX = 0.5
CYLINDER_SIDES = 24
SPHERE_LATITUDES, SPHERE_LONGITUDES = 10, 20
DEFAULT_DIFFUSE = (0.9, 0.45, 0.1)  # RenderEngineVtk's for a shape without one (measured)
AMBIENT = 0.0  # see the module docstring; fitted to VTK


@dataclass(frozen=True)
class Polytope:
    """A convex polytope in its own frame: vertices, faces (vertex indices, in order around the
    face) and outward unit face normals."""

    vertices: np.ndarray  # (n, 3)
    faces: tuple[np.ndarray, ...]
    normals: np.ndarray  # (f, 3)

    def transformed(self, X: np.ndarray) -> "Polytope":
        """The polytope moved by the 3 x 4 [R | p] (e.g. a capsule's end spheres)."""
        R, p = X[:, :3], X[:, 3]
        return Polytope(self.vertices @ R.T + p, self.faces, self.normals @ R.T)

    def scaled(self, s: np.ndarray) -> "Polytope":
        """The polytope stretched by s (3) along its axes (an ellipsoid from a sphere)."""
        normals = self.normals / np.asarray(s, float)
        return Polytope(self.vertices * s, self.faces,
                        normals / np.linalg.norm(normals, axis=1, keepdims=True))


def _ring_radius(r: float, n: int) -> float:
    """Vertex radius of an n-gon standing in for a circle of radius r (module docstring)."""
    return r / np.sqrt(np.cos(np.pi / n))


def box_polytope(size: np.ndarray) -> Polytope:
    """A box of edge lengths `size` centred on its frame."""
    h = 0.5 * np.asarray(size, float)
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                       float) * h
    # Corner index = 4 ix + 2 iy + iz; each face listed around its boundary.
    faces = (np.array([0, 1, 3, 2]), np.array([4, 6, 7, 5]),   # -x, +x
             np.array([0, 4, 5, 1]), np.array([2, 3, 7, 6]),   # -y, +y
             np.array([0, 2, 6, 4]), np.array([1, 5, 7, 3]))   # -z, +z
    normals = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]],
                       float)
    return Polytope(corners, faces, normals)


def cylinder_polytope(radius: float, length: float, sides: int = CYLINDER_SIDES) -> Polytope:
    """A cylinder about z, centred on its frame, as a prism of `sides` side faces."""
    a = 2 * np.pi * np.arange(sides) / sides
    rho = _ring_radius(radius, sides)
    ring = np.column_stack([rho * np.cos(a), rho * np.sin(a)])
    h = 0.5 * length
    vertices = np.vstack([np.column_stack([ring, np.full(sides, -h)]),
                          np.column_stack([ring, np.full(sides, h)])])
    k = np.arange(sides)
    sides_faces = tuple(np.array([i, (i + 1) % sides, sides + (i + 1) % sides, sides + i])
                        for i in k)
    mid = a + np.pi / sides
    normals = np.vstack([np.column_stack([np.cos(mid), np.sin(mid), np.zeros(sides)]),
                         [[0, 0, -1], [0, 0, 1]]])
    return Polytope(vertices, sides_faces + (k[::-1].copy(), sides + k), normals)


def sphere_polytope(radius: float, latitudes: int = SPHERE_LATITUDES,
                    longitudes: int = SPHERE_LONGITUDES) -> Polytope:
    """A sphere centred on its frame as latitude-longitude planar quads (triangles at the
    poles)."""
    rho = _ring_radius(radius, max(2 * latitudes, longitudes))
    theta = np.pi * np.arange(1, latitudes) / latitudes  # ring polar angles
    a = 2 * np.pi * np.arange(longitudes) / longitudes
    rings = [rho * np.column_stack([np.sin(t) * np.cos(a), np.sin(t) * np.sin(a),
                                    np.full(longitudes, np.cos(t))]) for t in theta]
    vertices = np.vstack([[[0, 0, rho]], *rings, [[0, 0, -rho]]])
    south = len(vertices) - 1
    faces, normals = [], []

    def ring(i: int, j: int) -> int:
        return 1 + i * longitudes + j % longitudes

    for j in range(longitudes):
        faces.append(np.array([0, ring(0, j), ring(0, j + 1)]))
        faces.append(np.array([south, ring(latitudes - 2, j + 1), ring(latitudes - 2, j)]))
        for i in range(latitudes - 2):
            faces.append(np.array([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1),
                                   ring(i, j + 1)]))
    for f in faces:
        c = vertices[f].mean(axis=0)
        n = np.cross(vertices[f[1]] - vertices[f[0]], vertices[f[2]] - vertices[f[0]])
        n /= np.linalg.norm(n)
        normals.append(n if n @ c > 0 else -n)
    return Polytope(vertices, tuple(faces), np.array(normals))


def hull_polytope(points: np.ndarray, faces: list[np.ndarray]) -> Polytope:
    """A convex polytope from a convex hull's vertices and faces (a mesh's stand-in)."""
    points = np.asarray(points, float)
    centre = points.mean(axis=0)
    normals = []
    for f in faces:
        p = points[f]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        n /= np.linalg.norm(n)
        normals.append(n if n @ (p.mean(axis=0) - centre) > 0 else -n)
    return Polytope(points, tuple(np.asarray(f) for f in faces), np.array(normals))


def shape_polytopes(shape: Shape) -> list[Polytope]:
    """The convex polytopes standing in for a SceneGraph shape (module docstring); [] for a shape
    this engine does not draw (a half space)."""
    if isinstance(shape, Box):
        return [box_polytope([shape.width(), shape.depth(), shape.height()])]
    if isinstance(shape, Cylinder):
        return [cylinder_polytope(shape.radius(), shape.length())]
    if isinstance(shape, Sphere):
        return [sphere_polytope(shape.radius())]
    if isinstance(shape, Ellipsoid):
        return [sphere_polytope(1.0).scaled([shape.a(), shape.b(), shape.c()])]
    if isinstance(shape, Capsule):
        r, h = shape.radius(), 0.5 * shape.length()
        end = sphere_polytope(r)
        return [cylinder_polytope(r, shape.length()),
                end.transformed(np.hstack([np.eye(3), [[0], [0], [h]]])),
                end.transformed(np.hstack([np.eye(3), [[0], [0], [-h]]]))]
    if isinstance(shape, Mesh | Convex):
        hull = shape.GetConvexHull()
        faces, i = [], 0
        data = hull.face_data()
        while i < len(data):
            faces.append(np.array(data[i + 1:i + 1 + data[i]]))
            i += 1 + data[i]
        return [hull_polytope(np.array([hull.vertex(k) for k in range(hull.num_vertices())]),
                              faces)]
    return []


@dataclass
class _Scene:
    """Every registered geometry's polytope faces stacked, for vectorised projection."""

    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    vertex_body: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    faces: list[np.ndarray] = field(default_factory=list)  # global vertex indices
    # The faces end to end, for vectorised gathers: their vertex indices, and the face across
    # each edge (edge i: vertex i to i + 1; -1 for none); face f at face_start[f], face_size[f].
    face_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    edge_neighbour: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    face_start: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    face_size: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    centroids: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    face_body: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    face_polytope: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    polytope_centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # in F
    polytope_body: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    polytope_vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), int))  # slices
    diffuse: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # per face, 0-1
    label: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))  # per face


@dataclass(frozen=True)
class _Visual:
    polytopes: tuple[Polytope, ...]  # in the coordinates of the frame the geometry is on
    diffuse: tuple[float, float, float]
    label: int
    body: int  # index of that frame among the scene's


def _stack(visuals: dict) -> _Scene:
    scene = _Scene()
    vertices, vertex_body, normals, centroids, face_body, diffuse, label = ([] for _ in range(7))
    face_polytope, polytope_centre, polytope_body, scene_slices = [], [], [], []
    offset = 0
    for visual in visuals.values():
        for poly in visual.polytopes:
            face_polytope.append(np.full(len(poly.faces), len(polytope_centre)))
            polytope_centre.append(poly.vertices.mean(axis=0))
            polytope_body.append(visual.body)
            scene_slices.append((offset, offset + len(poly.vertices)))
            vertices.append(poly.vertices)
            vertex_body.append(np.full(len(poly.vertices), visual.body))
            for f in poly.faces:
                scene.faces.append(f + offset)
                centroids.append(poly.vertices[f].mean(axis=0))
            normals.append(poly.normals)
            face_body.append(np.full(len(poly.faces), visual.body))
            diffuse.append(np.tile(visual.diffuse, (len(poly.faces), 1)))
            label.append(np.full(len(poly.faces), visual.label, np.int16))
            offset += len(poly.vertices)
    if vertices:
        scene.vertices, scene.vertex_body = np.vstack(vertices), np.concatenate(vertex_body)
        scene.normals, scene.centroids = np.vstack(normals), np.array(centroids)
        scene.face_body, scene.diffuse = np.concatenate(face_body), np.vstack(diffuse)
        scene.label = np.concatenate(label)
        scene.face_polytope = np.concatenate(face_polytope)
        scene.polytope_centre = np.array(polytope_centre)
        scene.polytope_body = np.array(polytope_body)
        scene.polytope_vertices = np.array(scene_slices)
        scene.face_vertices = np.concatenate(scene.faces)
        scene.edge_neighbour = _neighbours(scene.faces)
        scene.face_size = np.array([len(f) for f in scene.faces])
        scene.face_start = np.cumsum(scene.face_size) - scene.face_size
    return scene


def _neighbours(faces: list[np.ndarray]) -> np.ndarray:
    """The face across each edge of each face (faces sharing an edge's two vertices), -1 for
    none; the faces' edges end to end."""
    by_edge: dict[tuple[int, int], list[int]] = {}
    for i, f in enumerate(faces):
        for a, b in zip(f.tolist(), np.roll(f, -1).tolist(), strict=True):
            by_edge.setdefault((min(a, b), max(a, b)), []).append(i)
    return np.array([next((g for g in by_edge[(min(a, b), max(a, b))] if g != i), -1)
                     for i, f in enumerate(faces)
                     for a, b in zip(f.tolist(), np.roll(f, -1).tolist(), strict=True)], int)


def clip_near(polygon_C: np.ndarray, near: float) -> np.ndarray:
    """The part z >= near of a planar polygon (k, 3) in C (Sutherland-Hodgman, one plane)."""
    out = []
    for a, b in zip(polygon_C, np.roll(polygon_C, -1, axis=0), strict=True):
        if a[2] >= near:
            out.append(a)
        if (a[2] >= near) != (b[2] >= near):
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


@dataclass(frozen=True)
class FrontFaces:
    """The front faces of a view in painting order (convex bodies far to near): pixel polygons
    (float, OpenCV convention) end to end, shaded colours (0-255 RGB), index into the scene's
    faces, and the convex body (polytope) each belongs to; and each body's silhouette."""

    vertices: np.ndarray  # (n, 2): face i is vertices[offsets[i]:offsets[i + 1]]
    offsets: np.ndarray  # (k + 1,)
    outline: np.ndarray  # (n,) per edge (vertex j to j + 1 of its face): on the body's outline
    rgb: np.ndarray  # (k, 3) float
    index: np.ndarray  # (k,)
    polytope: np.ndarray  # (k,)
    starts: np.ndarray  # where each body's run of faces starts
    hulls: np.ndarray  # (h, 2) each body's silhouette (pixel polygon), in the same order, end
    hull_offsets: np.ndarray  # to end as the faces

    @property
    def polygons(self) -> list[np.ndarray]:
        """Each face's pixel polygon (views of `vertices`; the depth and label images')."""
        return np.split(self.vertices, self.offsets[1:-1]) if len(self.index) else []


def front_faces(scene: _Scene, X_CG: np.ndarray, K: np.ndarray, near: float, far: float,
                size: tuple[int, int], ambient: float = AMBIENT) -> FrontFaces:
    """Projects, culls, shades and orders the faces of `scene` for one view (module docstring).

    X_CG (bodies, 3, 4) are the bodies' poses in C; K the OpenCV-convention intrinsics; size
    (width, height)."""
    R, p = X_CG[..., :3], X_CG[..., 3]
    v = np.einsum("nij,nj->ni", R[scene.vertex_body], scene.vertices) + p[scene.vertex_body]
    n = np.einsum("nij,nj->ni", R[scene.face_body], scene.normals)
    c = np.einsum("nij,nj->ni", R[scene.face_body], scene.centroids) + p[scene.face_body]
    front = np.einsum("ij,ij->i", n, c) < 0
    uv, cut, kept, crossing = _cull(v, K, near, far, *size, front, scene.polytope_vertices,
                                    scene.face_polytope, scene.face_start, scene.face_size,
                                    scene.face_vertices)
    # Painter's order by convex body: its centre's distance from the optical centre (taken per
    # body, the same value for each of its faces).
    P = scene.polytope_body
    centre = np.einsum("nij,nj->ni", R[P], scene.polytope_centre) + p[P]
    distance = np.linalg.norm(centre, axis=1)
    order = np.argsort(-distance[scene.face_polytope[kept]], kind="stable")
    kept, crossing = kept[order], crossing[order]
    vertices, offsets, outline, poly, starts = _gather(
        kept, uv, front, scene.face_start, scene.face_size, scene.face_vertices,
        scene.edge_neighbour, scene.face_polytope)
    clipped = np.flatnonzero(crossing).tolist()
    if clipped:  # faces through the near plane: their clipped polygons, all edges outline
        polygons = np.split(vertices, offsets[1:-1])
        edges = np.split(outline, offsets[1:-1])
        for i in clipped:
            polygon_C = clip_near(v[scene.faces[kept[i]]], near)
            puv = polygon_C[:, :2] / polygon_C[:, 2:3] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
            polygons[i], edges[i] = np.clip(puv, -1e6, 1e6), np.ones(len(puv), bool)
        np.cumsum([len(q) for q in polygons], out=offsets[1:])
        vertices, outline = np.concatenate(polygons), np.concatenate(edges)
    lambert = np.clip(-n[kept, 2], 0.0, 1.0)
    rgb = 255.0 * scene.diffuse[kept] * (ambient + (1.0 - ambient) * lambert)[:, None]
    # A convex body's silhouette is the hull of all its projected vertices, unless the near
    # plane cuts it: then of its clipped front faces.
    uv32 = uv.astype(np.float32)
    hulls = []
    bodies = poly[starts]
    bounds = offsets[np.append(starts, len(kept))].tolist()  # each body's vertices
    for (a, b), start, stop, j in zip(scene.polytope_vertices[bodies].tolist(), bounds[:-1],
                                      bounds[1:], bodies.tolist(), strict=True):
        points = vertices[start:stop].astype(np.float32) if cut[j] else uv32[a:b]
        hulls.append(cv2.convexHull(points))
    hull_offsets = np.zeros(len(hulls) + 1, int)
    np.cumsum(list(map(len, hulls)), out=hull_offsets[1:])
    hull = np.concatenate(hulls).reshape(-1, 2).astype(float) if hulls else np.zeros((0, 2))
    return FrontFaces(vertices, offsets, outline, rgb, kept, poly, starts, hull, hull_offsets)


@njit(cache=True, error_model="numpy")
def _cull(v: np.ndarray, K: np.ndarray, near: float, far: float, width: int, height: int,
          front: np.ndarray, polytope_vertices: np.ndarray, face_polytope: np.ndarray,
          face_start: np.ndarray, face_size: np.ndarray, face_vertices: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`front_faces`' projection and culling, compiled (numpy's dozen calls on small arrays
    cost more than the work): the vertices' pixel coordinates u = fx x / z + cx, v likewise;
    per convex body whether the near plane cuts it; the front faces of the bodies seen, less
    those wholly behind the near plane, and whether the near plane cuts each. Culled: a body
    behind the near plane, beyond the far one, or off the image (unless the near plane cuts
    it: its faces are then checked one by one)."""
    uv = np.empty((v.shape[0], 2))
    for i in range(v.shape[0]):
        z = v[i, 2]
        # Points at or behind the optical centre only occur in faces clipped later.
        uv[i, 0] = _finite(v[i, 0] / z * K[0, 0] + K[0, 2])
        uv[i, 1] = _finite(v[i, 1] / z * K[1, 1] + K[1, 2])
    bodies = polytope_vertices.shape[0]
    cut, seen = np.empty(bodies, np.bool_), np.empty(bodies, np.bool_)
    for j in range(bodies):
        a, b = polytope_vertices[j, 0], polytope_vertices[j, 1]
        span = np.arange(a, b)
        zmin, zmax = _extent(v[:, 2], span)
        umin, umax = _extent(uv[:, 0], span)
        vmin, vmax = _extent(uv[:, 1], span)
        cut[j] = zmin < near
        on_image = umax >= -1 and vmax >= -1 and umin <= width and vmin <= height
        seen[j] = zmax >= near and zmin <= far and (on_image or cut[j])
    kept = np.empty(face_polytope.shape[0], np.int64)
    crossing = np.empty(face_polytope.shape[0], np.bool_)
    m = 0
    for f in range(face_polytope.shape[0]):
        j = face_polytope[f]
        if front[f] and seen[j]:
            through = False
            if cut[j]:
                zmin, zmax = _extent(v[:, 2], face_vertices[face_start[f]:face_start[f]
                                                            + face_size[f]])
                through = zmin < near
                if through and zmax < near:  # wholly behind
                    continue
            kept[m], crossing[m] = f, through
            m += 1
    return uv, cut, kept[:m], crossing[:m]


@njit(cache=True)
def _gather(kept: np.ndarray, uv: np.ndarray, front: np.ndarray, face_start: np.ndarray,
            face_size: np.ndarray, face_vertices: np.ndarray, edge_neighbour: np.ndarray,
            face_polytope: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The faces `kept`'s pixel polygons end to end and where each starts; per edge whether it
    is on its body's outline (the face across it faces away, or there is none); each face's
    convex body, and where each body's run of faces starts."""
    offsets = np.zeros(kept.shape[0] + 1, np.int64)
    for i in range(kept.shape[0]):
        offsets[i + 1] = offsets[i] + face_size[kept[i]]
    vertices = np.empty((offsets[-1], 2))
    outline = np.empty(offsets[-1], np.bool_)
    poly, starts = np.empty(kept.shape[0], np.int64), np.empty(kept.shape[0], np.int64)
    bodies = 0
    for i in range(kept.shape[0]):
        o, poly[i] = face_start[kept[i]], face_polytope[kept[i]]
        for j in range(face_size[kept[i]]):
            at = face_vertices[o + j]
            vertices[offsets[i] + j, 0], vertices[offsets[i] + j, 1] = uv[at, 0], uv[at, 1]
            across = edge_neighbour[o + j]
            outline[offsets[i] + j] = across < 0 or not front[across]
        if i == 0 or poly[i] != poly[i - 1]:
            starts[bodies] = i
            bodies += 1
    return vertices, offsets, outline, poly, starts[:bodies]


@njit(cache=True)
def _finite(x: float) -> float:
    """np.clip(np.nan_to_num(x), -1e6, 1e6)."""
    return 0.0 if np.isnan(x) else min(max(x, -1e6), 1e6)


@njit(cache=True)
def _extent(x: np.ndarray, at: np.ndarray) -> tuple[float, float]:
    """x[at].min(), x[at].max() (NaN if any is)."""
    lo = hi = x[at[0]]
    for i in at[1:]:
        if x[i] < lo or np.isnan(x[i]):
            lo = x[i]
        if x[i] > hi or np.isnan(x[i]):
            hi = x[i]
    return lo, hi


def inset_polygons(P: np.ndarray, d: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex polygons P (m, k, 2) with edge i (vertex i to i + 1) moved inwards by d (scalar or
    (m, k)), and whether each is still a polygon (one narrower than the insets turns inside
    out).

    Vertex i moves by v with v . n_p = d_p (its edge before) and v . n = d (its edge after), for
    inward unit normals n_p, n with c = n_p . n: v = a n_p + b n, a = (d_p - d c) / (1 - c^2),
    b = (d - d_p c) / (1 - c^2); when both move by the same d, v = d (n_p + n) / (1 + c)."""
    P = np.asarray(P, float)
    m, k = P.shape[:2]
    if k == 0:  # no vertex: no polygon
        return P.copy(), np.zeros(m, bool)
    uniform = bool(np.isscalar(d))
    dv = np.full(m * k, float(d)) if uniform else np.asarray(d, float).reshape(m * k)
    moved, valid = _inset_ragged(np.ascontiguousarray(P.reshape(m * k, 2)),
                                 np.arange(0, m * k + 1, k), np.ascontiguousarray(dv), uniform)
    return moved.reshape(m, k, 2), valid


@njit(cache=True, error_model="numpy")
def _inset_ragged(V: np.ndarray, offsets: np.ndarray, d: np.ndarray, uniform: bool
                  ) -> tuple[np.ndarray, np.ndarray]:
    """inset_polygons over polygons of any sizes, V[offsets[i]:offsets[i + 1]] each, d per
    vertex (its edge after); uniform: every d is the same (the shorter form). Compiled: the
    renderer insets a few hundred small polygons an image (issue 14: 1.3 ms in numpy); the
    colour image's strokes do it in `_stroke_polygons`, with the same `_inset_one`."""
    out = np.empty_like(V)
    valid = np.empty(offsets.shape[0] - 1, np.bool_)
    scratch = np.empty((4, _longest(offsets)))
    for i in range(offsets.shape[0] - 1):
        valid[i] = _inset_one(V, offsets[i], offsets[i + 1] - offsets[i], d, uniform, out,
                              scratch)
    return out, valid


@njit(cache=True)
def _longest(offsets: np.ndarray) -> int:
    longest = 0
    for i in range(offsets.shape[0] - 1):
        longest = max(longest, offsets[i + 1] - offsets[i])
    return longest


@njit(cache=True)
def _inset_one(V: np.ndarray, o: int, k: int, d: np.ndarray, uniform: bool, out: np.ndarray,
               scratch: np.ndarray) -> bool:
    """Insets the polygon V[o:o + k] into out[o:o + k] (`_inset_ragged`); whether it is still
    one. scratch: (4, >= k)."""
    nx, ny, ex, ey = scratch[0], scratch[1], scratch[2], scratch[3]
    sign = 1.0 if _area2(V, o, k) >= 0 else -1.0
    ok = True
    for j in range(k):
        a = (j + 1) % k
        ex[j], ey[j] = V[o + a, 0] - V[o + j, 0], V[o + a, 1] - V[o + j, 1]
        length = np.hypot(ex[j], ey[j])
        ok = ok and length > 1e-9
        inverse = sign / length
        nx[j], ny[j] = -ey[j] * inverse, ex[j] * inverse  # inward unit normals
    for j in range(k):
        b = (j - 1) % k
        px, py = nx[b], ny[b]  # of the vertex's edge before
        c = nx[j] * px + ny[j] * py
        x, y = V[o + j, 0], V[o + j, 1]
        if uniform:
            scale = d[o + j] / (1.0 + c)
            mx, my = x + scale * (nx[j] + px), y + scale * (ny[j] + py)
        else:
            dj, dp = d[o + j], d[o + b]
            s2 = 1.0 - c * c
            # Nearly parallel edges: the general form is ill-conditioned; their mean inset.
            if s2 > 1e-9:
                a_, b_ = (dp - dj * c) / s2, (dj - dp * c) / s2
            else:
                a_ = b_ = 0.5 * (dj + dp) / (1.0 + c)
            mx, my = x + a_ * px + b_ * nx[j], y + a_ * py + b_ * ny[j]
        ok = ok and np.isfinite(mx) and np.isfinite(my)
        out[o + j, 0], out[o + j, 1] = mx, my
    for j in range(k):
        a = (j + 1) % k
        ok = ok and ((out[o + a, 0] - out[o + j, 0]) * ex[j]
                     + (out[o + a, 1] - out[o + j, 1]) * ey[j]) > 0
    return ok


@njit(cache=True, inline="always")
def _area2(V: np.ndarray, o: int, k: int) -> float:
    """Twice the signed area of the polygon V[o:o + k] (its sign is the winding)."""
    total = 0.0
    for j in range(k):
        a = o + (j + 1) % k
        total += V[o + j, 0] * V[a, 1] - V[a, 0] * V[o + j, 1]
    return total


@njit(cache=True)
def _pairwise_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's float sum of a[lo:lo + n] (pairwise_sum in numpy's loops_utils.h), bit for bit
    up to the sign of a zero sum, so that compiled code reproduces np.sum: up to 128 terms in
    8 partial sums, more halved (each half's length a multiple of 8) and the halves' sums added.
    The halving runs on explicit stacks, left half first (numba 0.68 crashed loading a cached
    kernel that called a recursive one)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    lows, sizes, joins = np.empty(256, np.int64), np.empty(256, np.int64), np.empty(256, np.bool_)
    sums = np.empty(128)
    lows[0], sizes[0], joins[0] = lo, n, False
    top, done = 1, 0
    while top:
        top -= 1
        low, size = lows[top], sizes[top]
        if joins[top]:  # both halves summed: add them
            done -= 1
            sums[done - 1] += sums[done]
        elif size > 128:
            half = size // 2
            half -= half % 8
            lows[top], lows[top + 1], lows[top + 2] = low, low + half, low
            sizes[top], sizes[top + 1], sizes[top + 2] = size, size - half, half
            joins[top], joins[top + 1], joins[top + 2] = True, False, False
            top += 3
        else:
            sums[done] = _block_sum(a, low, size)
            done += 1
    return sums[0]


@njit(cache=True)
def _block_sum(a: np.ndarray, lo: int, n: int) -> float:
    """numpy's pairwise_sum of a[lo:lo + n] for n <= 128."""
    if n < 8:
        total = -0.0
        for i in range(n):
            total += a[lo + i]
        return total
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    for i in range(lo + 8, lo + n - n % 8, 8):
        r0, r1, r2, r3 = r0 + a[i], r1 + a[i + 1], r2 + a[i + 2], r3 + a[i + 3]
        r4, r5, r6, r7 = r4 + a[i + 4], r5 + a[i + 5], r6 + a[i + 6], r7 + a[i + 7]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(n - n % 8, n):
        total += a[lo + i]
    return total


@njit(cache=True)
def _to_fixed(x: float) -> np.int32:
    """_fixed of one coordinate; out of int32's range (or NaN) numpy's astype gives INT32_MIN on
    x86, so does this."""
    r = np.rint(x * (1 << SHIFT))
    return np.int32(r) if -2147483648.0 <= r <= 2147483647.0 else np.int32(-2147483648)


@njit(cache=True, error_model="numpy")
def _stroke_polygons(V: np.ndarray, offsets: np.ndarray, outline: np.ndarray, hulls: np.ndarray,
                     hull_offsets: np.ndarray, starts: np.ndarray, general: bool, uniform: bool
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """`strokes`' polygons in one compiled pass (a few hundred small ones an image, where
    numpy's per-call overhead dominated): the fixed-point vertices end to end in painting
    order, where each stroke starts, its colour's row (body i's silhouette i, face j
    bodies + j) and each face's image area (as strokes took it with np.sum).

    general, uniform: False, True, `_inset_one`'s two forms, passed in rather than written
    here, where numba would compile _inset_one once more for each constant (0.7 s each)."""
    faces, bodies = offsets.shape[0] - 1, hull_offsets.shape[0] - 1
    scratch = np.empty((4, max(_longest(offsets), _longest(hull_offsets))))
    d, sample, terms = np.empty(V.shape[0]), np.empty(V.shape[0]), np.empty(V.shape[0])
    for j in range(V.shape[0]):
        d[j] = SAMPLE_GROWTH_PX + 0.5 if outline[j] else SAMPLE_GROWTH_PX
        sample[j] = SAMPLE_GROWTH_PX
    moved, valid, area = np.empty_like(V), np.empty(faces, np.bool_), np.empty(faces)
    for i in range(faces):
        o, k = offsets[i], offsets[i + 1] - offsets[i]
        for j in range(k):
            a = o + (j + 1) % k
            terms[o + j] = V[o + j, 0] * V[a, 1] - V[a, 0] * V[o + j, 1]
        area[i] = 0.5 * np.abs(_pairwise_sum(terms, o, k))
        valid[i] = (_inset_one(V, o, k, d, general, moved, scratch)
                    or _inset_one(V, o, k, sample, uniform, moved, scratch))
    silhouette = np.empty_like(hulls)
    aa = np.empty(hulls.shape[0])
    aa[:] = AA_GROWTH_PX
    fixed = np.empty((V.shape[0] + hulls.shape[0], 2), np.int32)
    where = np.empty(faces + bodies + 1, np.int64)
    row = np.empty(faces + bodies, np.int64)
    n = s = 0
    for i in range(bodies):
        o, k = hull_offsets[i], hull_offsets[i + 1] - hull_offsets[i]
        source = silhouette if _inset_one(hulls, o, k, aa, uniform, silhouette, scratch) else hulls
        where[s], row[s] = n, i
        s += 1
        for j in range(k):
            fixed[n, 0], fixed[n, 1] = _to_fixed(source[o + j, 0]), _to_fixed(source[o + j, 1])
            n += 1
        for f in range(starts[i], starts[i + 1] if i + 1 < bodies else faces):
            if valid[f]:
                where[s], row[s] = n, bodies + f
                s += 1
                for j in range(offsets[f], offsets[f + 1]):
                    fixed[n, 0], fixed[n, 1] = _to_fixed(moved[j, 0]), _to_fixed(moved[j, 1])
                    n += 1
    where[s] = n
    return fixed[:n], where[:s + 1], row[:s], area


def warm_up() -> None:
    """Compiles (or loads from numba's cache) the renderer's kernels by drawing a box: seconds
    of CPU once per checkout, which a first image would otherwise pay."""
    scene = _stack({0: _Visual((box_polytope([1.0, 1.0, 1.0]),), DEFAULT_DIFFUSE, 0, 0)})
    X_CB = np.hstack([np.eye(3), [[0.0], [0.0], [3.0]]])[None]
    faces = front_faces(scene, X_CB, np.array([[10.0, 0, 4], [0, 10, 4], [0, 0, 1]]), 0.1, 10.0,
                        (8, 8))
    strokes(faces)
    _inset_each(faces.polygons, SAMPLE_GROWTH_PX)


def _fixed(P: np.ndarray) -> np.ndarray:
    return np.round(P * (1 << SHIFT)).astype(np.int32)


def _inset_each(polygons: list[np.ndarray], d: float) -> list[np.ndarray | None]:
    """inset_polygons over polygons of any sizes (in one compiled pass), in fixed point; None
    where the polygon turned inside out."""
    if not polygons:
        return []
    offsets = np.zeros(len(polygons) + 1, np.int64)
    np.cumsum([len(q) for q in polygons], out=offsets[1:])
    V = np.ascontiguousarray(np.concatenate(polygons), dtype=float)
    moved, valid = _inset_ragged(V, offsets, np.full(len(V), float(d)), True)
    fixed = _fixed(moved)
    return [fixed[a:b] if ok else None
            for a, b, ok in zip(offsets[:-1].tolist(), offsets[1:].tolist(), valid.tolist(),
                                strict=True)]


def strokes(faces: FrontFaces) -> list[tuple[np.ndarray, tuple, int]]:
    """What `paint` fills, in order: per convex body its silhouette anti-aliased and moved in by
    `AA_GROWTH_PX`, so that its edge pixels get their area coverage, in the mean colour of its
    faces; then each face point-sampled and moved in by `SAMPLE_GROWTH_PX` + 1/2 px, so that it
    sets only the pixels it covers whole (module docstring). Each stroke is (fixed-point
    polygon, RGBA, cv2 line type).

    A face's outline edges move in by the fill's growth + 1/2 px (whole pixels only, the
    silhouette stroke has the rest), its edges between two front faces by the growth alone (the
    faces meet there as point-sampled faces do, without a seam). A face too narrow for that (a
    bar's side seen edge-on) is point-sampled as it is: its own shade then reaches the outline,
    instead of the body's mean colour; one narrower still is left out. A silhouette too narrow
    to move in is filled as it is."""
    if not len(faces.index):
        return []
    fixed, where, row, area = _stroke_polygons(faces.vertices, faces.offsets, faces.outline,
                                               faces.hulls, faces.hull_offsets, faces.starts,
                                               False, True)
    # The outline's colour: the faces' mean weighted by their image areas (+ a little, so an
    # edge-on body still has one).
    w = area[:, None] + 1e-3
    bodies = len(faces.starts)
    colours = np.empty((bodies + len(area), 4))
    colours[:bodies, :3] = (np.add.reduceat(faces.rgb * w, faces.starts, axis=0)
                            / np.add.reduceat(w, faces.starts, axis=0))
    colours[bodies:, :3] = faces.rgb
    colours[:, 3] = 255.0
    where = where.tolist()
    return list(zip([fixed[a:b] for a, b in zip(where[:-1], where[1:], strict=True)],
                    map(tuple, colours[row].tolist()),
                    np.where(row < bodies, cv2.LINE_AA, cv2.LINE_8).tolist(), strict=True))


def _intrinsics(camera_core: RenderCameraCore) -> tuple[np.ndarray, tuple[int, int], float, float]:
    """OpenCV-convention K (module docstring: VTK's half pixel), image size, clipping range."""
    info = camera_core.intrinsics()
    K = np.array([[info.focal_x(), 0.0, info.center_x() - 0.5],
                  [0.0, info.focal_y(), info.center_y() - 0.5], [0.0, 0.0, 1.0]])
    clipping = camera_core.clipping()
    return K, (info.width(), info.height()), clipping.near(), clipping.far()


def scene_from_inspector(inspector: SceneGraphInspector, name: str = RENDERER_NAME,
                         default_diffuse: tuple[float, float, float] = DEFAULT_DIFFUSE
                         ) -> tuple[_Scene, list]:
    """Every perception geometry of a SceneGraph as polytopes in its frame's coordinates, and
    the frame ids the scene's bodies move with (one body per frame)."""
    frames: dict = {}
    visuals: dict = {}
    for gid in inspector.GetAllGeometryIds(Role.kPerception):
        props = inspector.GetPerceptionProperties(gid)
        if props.HasProperty("renderer", "accepting") and name not in props.GetProperty(
                "renderer", "accepting"):
            continue
        polytopes = shape_polytopes(inspector.GetShape(gid))
        if not polytopes:
            continue
        X_FG = inspector.GetPoseInFrame(gid).GetAsMatrix34()
        rgba = props.GetPropertyOrDefault("phong", "diffuse", Rgba(*default_diffuse))
        label = props.GetPropertyOrDefault("label", "id", RenderLabel.kDontCare)
        frame = inspector.GetFrameId(gid)
        body = frames.setdefault(frame, len(frames))
        visuals[gid] = _Visual(tuple(p.transformed(X_FG) for p in polytopes),
                               (rgba.r(), rgba.g(), rgba.b()), int(label), body)
    return _stack(visuals), list(frames)


class RasterCamera(LeafSystem):
    """A camera that draws SceneGraph's perception geometry by projection and polygon fill
    (module docstring), with RgbdSensor's ports and camera description.

    .. pydrake_system::

        name: RasterCamera
        input_ports:
        - geometry_query
        output_ports:
        - color_image
        - depth_image_32f
        - label_image

    The camera C sits at X_PB (times the core's sensor pose) in SceneGraph frame `parent_id`.
    The scene is read from the Context's SceneGraph inspector and rebuilt only when its
    perception geometry changes (a cache of a pure function of the geometry version).
    """

    def __init__(self, parent_id: FrameId, X_PB: RigidTransform, color_camera: ColorRenderCamera,
                 depth_camera: DepthRenderCamera, ambient: float = AMBIENT,
                 clear_color: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        super().__init__()
        self._parent = parent_id
        self._X_PC = (X_PB @ color_camera.core().sensor_pose_in_camera_body()).GetAsMatrix4()
        self._X_PD = (X_PB @ depth_camera.core().sensor_pose_in_camera_body()).GetAsMatrix4()
        self._color, self._depth = color_camera, depth_camera
        self._ambient = float(ambient)
        self._clear = (*(round(255 * c) for c in clear_color), 255)
        self._cache: tuple | None = None  # (GeometryVersion, _Scene, frame ids)
        self._query = self.DeclareAbstractInputPort("geometry_query",
                                                    AbstractValue.Make(QueryObject()))
        w, h = color_camera.core().intrinsics().width(), color_camera.core().intrinsics().height()
        dw = depth_camera.core().intrinsics().width()
        dh = depth_camera.core().intrinsics().height()
        self._color_port = self.DeclareAbstractOutputPort(
            "color_image", lambda: AbstractValue.Make(ImageRgba8U(w, h)), self._calc_color)
        self._depth_port = self.DeclareAbstractOutputPort(
            "depth_image_32f", lambda: AbstractValue.Make(ImageDepth32F(dw, dh)),
            self._calc_depth)
        self._label_port = self.DeclareAbstractOutputPort(
            "label_image", lambda: AbstractValue.Make(ImageLabel16I(w, h)), self._calc_label)

    def query_object_input_port(self) -> InputPort:
        return self._query

    def color_image_output_port(self) -> OutputPort:
        return self._color_port

    def depth_image_32F_output_port(self) -> OutputPort:
        return self._depth_port

    def label_image_output_port(self) -> OutputPort:
        return self._label_port

    def _view(self, context: Context, X_PC: np.ndarray, core: RenderCameraCore
              ) -> tuple[_Scene, FrontFaces, np.ndarray, np.ndarray]:
        query = self._query.Eval(context)
        inspector = query.inspector()
        version = inspector.geometry_version()
        if self._cache is None or not self._cache[0].IsSameAs(version, Role.kPerception):
            self._cache = (version, *scene_from_inspector(inspector))
        _, scene, frames = self._cache
        X_WP = query.GetPoseInWorld(self._parent).GetAsMatrix4()
        X_CW = np.linalg.inv(X_WP @ X_PC)
        X_WF = np.array([query.GetPoseInWorld(f).GetAsMatrix34() for f in frames]
                        ).reshape(-1, 3, 4)
        X_CF = X_CW[:3, :3] @ X_WF
        X_CF[..., 3] += X_CW[:3, 3]
        K, size, near, far = _intrinsics(core)
        return scene, front_faces(scene, X_CF, K, near, far, size, self._ambient), X_CF, K

    def _calc_color(self, context: Context, output: AbstractValue) -> None:
        _, faces, _, _ = self._view(context, self._X_PC, self._color.core())
        image = output.get_mutable_value().mutable_data
        paint(image, faces, self._clear)

    def _calc_depth(self, context: Context, output: AbstractValue) -> None:
        scene, faces, X_CF, K = self._view(context, self._X_PD, self._depth.core())
        image = output.get_mutable_value().mutable_data
        index = face_index_image(faces, image.shape[1::-1])
        depth = plane_depth(index, face_planes(scene, faces, X_CF), K)
        depth_range = self._depth.depth_range()
        depth[depth < depth_range.min_depth()] = 0.0  # Drake's "too close"
        depth[depth > depth_range.max_depth()] = np.inf  # "too far" (and the background)
        image[..., 0] = depth

    def _calc_label(self, context: Context, output: AbstractValue) -> None:
        scene, faces, _, _ = self._view(context, self._X_PC, self._color.core())
        image = output.get_mutable_value().mutable_data
        index = face_index_image(faces, image.shape[1::-1])
        labels = np.append(scene.label[faces.index], np.int16(int(RenderLabel.kEmpty)))
        image[..., 0] = labels[index]


def paint(image: np.ndarray, faces: FrontFaces, clear: tuple[int, int, int, int]) -> None:
    """Fills the H x W x 4 `image` with the clear colour, then the faces far to near."""
    # One 32-bit store per pixel: numpy broadcasting a 4-tuple is ~10x slower.
    image.view(np.uint32)[...] = np.array(clear, np.uint8).view(np.uint32)[0]
    for polygon, rgba, line_type in strokes(faces):
        cv2.fillConvexPoly(image, polygon, rgba, line_type, SHIFT)


def face_index_image(faces: FrontFaces, size: tuple[int, int]) -> np.ndarray:
    """Each pixel's front face (its position in `faces`); len(faces) for the background."""
    width, height = size
    index = np.full((height, width), len(faces.index), np.int32)
    # Each pixel whose centre a face covers (point sampling, as VTK's).
    sampled = _inset_each(faces.polygons, SAMPLE_GROWTH_PX)
    for k, polygon in enumerate(sampled):
        if polygon is not None:
            cv2.fillConvexPoly(index, polygon, k, cv2.LINE_8, SHIFT)
    return index


def face_planes(scene: _Scene, faces: FrontFaces, X_CF: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """The planes n_C . p = d of the front faces, in C."""
    body = scene.face_body[faces.index]
    R, p = X_CF[body, :, :3], X_CF[body, :, 3]
    n = np.einsum("nij,nj->ni", R, scene.normals[faces.index])
    c = np.einsum("nij,nj->ni", R, scene.centroids[faces.index]) + p
    return n, np.einsum("ij,ij->i", n, c)


def plane_depth(index: np.ndarray, plane: tuple[np.ndarray, np.ndarray], K: np.ndarray
                ) -> np.ndarray:
    """z of each pixel's face plane n . p = d along the pixel's ray (inf for the background)."""
    n, d = plane
    height, width = index.shape
    x = (np.arange(width) - K[0, 2]) / K[0, 0]
    y = (np.arange(height) - K[1, 2]) / K[1, 1]
    n_all = np.vstack([n, [0.0, 0.0, 1.0]])
    d_all = np.append(d, np.inf)
    nk = n_all[index]
    with np.errstate(divide="ignore", invalid="ignore"):
        z = d_all[index] / (nk[..., 0] * x[None, :] + nk[..., 1] * y[:, None] + nk[..., 2])
    z[~np.isfinite(z) | (z <= 0)] = np.inf
    return z.astype(np.float32)


