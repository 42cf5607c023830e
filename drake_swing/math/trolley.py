"""The conveyor trolley: geometry description, mass properties, SDF and visual segment model.

`models/trolley/trolley.yaml` lists the welded bars of the trolley frame in its frame B (origin at
the pivot P, z up). Everything else about the trolley is derived from it here:

- the rigid-body mass properties: each bar is a solid box w x w x L of steel; its inertia about
  its centre is m/12 (w^2 + L^2) across the bar and m/12 (2 w^2) along it, rotated into B and
  shifted to the pivot with the parallel-axis theorem (the overlaps at welded corners, a few
  cm^3, are counted twice; that changes the mass by < 1 %);
- the SDF the simulator loads: the trolley link hangs from the pivot through three revolute
  joints x -> y -> z (two massless gimbal links), so the joint angles are the XYZ Euler angles
  phi of the paper's eq. 11 and R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z);
- the estimator's visual model: the N_g line segments (p_j^B, q_j^B) of eq. 26-28, the bar
  centre lines.

Equivalent pendulum length. A rigid body of mass m with centre of mass at distance d below the
pivot and moment of inertia I_a about a horizontal axis a through the pivot swings, for small
angles, like a point-mass pendulum of length L_eq,a = I_a / (m d) (period 2 pi sqrt(L_eq / g)).
The paper's model is a point mass, so the length it estimates (theta_3) is best compared with
L_eq; a plane frame has different L_eq about x and y, so both are reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from drake_swing.resources import resolve

TROLLEY_GEOMETRY_URL = "package://drake_swing/trolley/trolley.yaml"
TROLLEY_SDF_URL = "package://drake_swing/trolley/trolley.sdf"
TROLLEY_BODY = "trolley"
TROLLEY_JOINTS = ("trolley_x", "trolley_y", "trolley_z")
G = 9.81


@dataclass(frozen=True)
class Bar:
    name: str
    p_B: np.ndarray
    q_B: np.ndarray
    hook: bool = False

    @property
    def length(self) -> float:
        return float(np.linalg.norm(self.q_B - self.p_B))


@dataclass(frozen=True)
class MassProperties:
    """Mass, centre of mass p_BCm and rotational inertia about the pivot, I_BP (expressed in B)."""

    mass: float
    p_BCm: np.ndarray
    I_BP: np.ndarray

    def combined(self, other: MassProperties) -> MassProperties:
        m = self.mass + other.mass
        return MassProperties(m, (self.mass * self.p_BCm + other.mass * other.p_BCm) / m,
                              self.I_BP + other.I_BP)

    def inertia_about_com(self) -> np.ndarray:
        c = self.p_BCm
        return self.I_BP - self.mass * (np.dot(c, c) * np.eye(3) - np.outer(c, c))

    def equilibrium_angles(self) -> np.ndarray:
        """Joint angles (phi_x, phi_y) at which the centre of mass hangs straight below the pivot.

        Solves Rx(phi_x) Ry(phi_y) p_BCm = (0, 0, -|p_BCm|).
        """
        cx, cy, cz = self.p_BCm
        # Rx leaves x alone, so Ry alone must zero the world x of the CoM ...
        phi_y = np.arctan2(cx, -cz)
        # ... leaving it at (0, cy, cz') for Rx to bring straight down.
        cz_rot = -np.sin(phi_y) * cx + np.cos(phi_y) * cz
        phi_x = np.arctan2(-cy, -cz_rot)
        return np.array([phi_x, phi_y])

    def equivalent_length(self) -> np.ndarray:
        """L_eq about the world x and y axes at the equilibrium, in metres (module docstring)."""
        from drake_swing.math.euler import rotation_xyz

        R_WB = rotation_xyz(np.r_[self.equilibrium_angles(), 0.0])
        I_WP = R_WB @ self.I_BP @ R_WB.T
        d = float(np.linalg.norm(self.p_BCm))
        return np.array([I_WP[0, 0], I_WP[1, 1]]) / (self.mass * d)


@dataclass(frozen=True)
class TrolleyGeometry:
    bar_width: float
    density: float
    bars: tuple[Bar, ...] = field(default_factory=tuple)

    @property
    def segments_B(self) -> np.ndarray:
        """The visual model of eq. 26-28: (N_g, 2, 3) array of bar centre-line endpoints in B."""
        return np.stack([np.stack([b.p_B, b.q_B]) for b in self.bars])

    @property
    def hooks(self) -> tuple[Bar, ...]:
        return tuple(b for b in self.bars if b.hook)

    def hook(self, name: str) -> Bar:
        for b in self.hooks:
            if b.name == name:
                return b
        names = ", ".join(b.name for b in self.hooks)
        raise ValueError(f"no loading hook named {name!r}; the trolley has: {names}")

    def bar_points_B(self, spacing_m: float = 0.01) -> np.ndarray:
        """(N, 3) points along every bar's centre line, at most `spacing_m` apart, in B."""
        return np.concatenate([
            b.p_B + np.linspace(0.0, 1.0, max(2, int(np.ceil(b.length / spacing_m)) + 1))[:, None]
            * (b.q_B - b.p_B) for b in self.bars])

    def bar_rotation(self, bar: Bar) -> np.ndarray:
        """R_BX of a bar's own frame X, whose z axis runs along the bar from p to q."""
        z = (bar.q_B - bar.p_B) / bar.length
        helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x = np.cross(helper, z)
        x /= np.linalg.norm(x)
        return np.column_stack([x, np.cross(z, x), z])

    def mass_properties(self) -> MassProperties:
        w, rho = self.bar_width, self.density
        total = MassProperties(0.0, np.zeros(3), np.zeros((3, 3)))
        for bar in self.bars:
            m = rho * w * w * bar.length
            c = 0.5 * (bar.p_B + bar.q_B)
            L = bar.length
            I_X = np.diag([m / 12 * (w * w + L * L), m / 12 * (w * w + L * L), m / 6 * w * w])
            R = self.bar_rotation(bar)
            I_BP = R @ I_X @ R.T + m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
            part = MassProperties(m, c, I_BP)
            total = part if total.mass == 0.0 else total.combined(part)
        return total


def load_radius(mass: float, density: float) -> float:
    """Radius of the solid sphere that models an extra load of `mass` (paper Figure 7a)."""
    return float((3.0 * mass / (4.0 * np.pi * density)) ** (1.0 / 3.0))


def load_mass_properties(mass: float, p_BL: np.ndarray, density: float) -> MassProperties:
    """An extra load: a solid sphere of `density` centred at p_BL, in the trolley's form."""
    p = np.asarray(p_BL, dtype=float)
    r = load_radius(mass, density)
    I_own = 0.4 * mass * r * r * np.eye(3)
    return MassProperties(mass, p, I_own + mass * (np.dot(p, p) * np.eye(3) - np.outer(p, p)))


def load_geometry(url: str = TROLLEY_GEOMETRY_URL) -> TrolleyGeometry:
    path = resolve(url)
    data = yaml.safe_load(Path(path).read_text())
    for key in ("bar_width_m", "density_kg_m3", "bars"):
        if key not in data:
            raise ValueError(f"{url}: missing key {key!r}")
    bars = []
    for i, entry in enumerate(data["bars"]):
        try:
            bar = Bar(str(entry["name"]), np.array(entry["p_B"], float),
                      np.array(entry["q_B"], float), bool(entry.get("hook", False)))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{url}: bars[{i}] needs name, p_B [x,y,z], q_B [x,y,z]: {e}") from e
        if bar.p_B.shape != (3,) or bar.q_B.shape != (3,) or bar.length <= 0:
            raise ValueError(f"{url}: bars[{i}] ({bar.name}) needs distinct 3-D points p_B, q_B")
        bars.append(bar)
    return TrolleyGeometry(float(data["bar_width_m"]), float(data["density_kg_m3"]), tuple(bars))


def _pose(p: np.ndarray, R: np.ndarray) -> str:
    from pydrake.math import RollPitchYaw, RotationMatrix

    rpy = RollPitchYaw(RotationMatrix(R)).vector()
    return " ".join(f"{v:.12g}" for v in (*p, *rpy))


# SDF gives a link without <inertial> 1 kg; the pivot and the gimbal links carry nothing.
_MASSLESS = """
      <inertial><mass>0</mass><inertia><ixx>0</ixx><iyy>0</iyy><izz>0</izz>
        <ixy>0</ixy><ixz>0</ixz><iyz>0</iyz></inertia></inertial>
    """


def to_sdf(geometry: TrolleyGeometry) -> str:
    """The SDF of the trolley hanging from its pivot (module docstring)."""
    mp = geometry.mass_properties()
    I_BCm = mp.inertia_about_com()
    inertia = "".join(
        f"<i{a}{b}>{I_BCm[i, j]:.12g}</i{a}{b}>"
        for (i, a), (j, b) in [((0, "x"), (0, "x")), ((1, "y"), (1, "y")), ((2, "z"), (2, "z")),
                               ((0, "x"), (1, "y")), ((0, "x"), (2, "z")), ((1, "y"), (2, "z"))]
    )
    w = geometry.bar_width
    shapes = []
    for bar in geometry.bars:
        pose = _pose(0.5 * (bar.p_B + bar.q_B), geometry.bar_rotation(bar))
        box = f"<box><size>{w:.6g} {w:.6g} {bar.length:.12g}</size></box>"
        shapes.append(f"""
      <visual name="{bar.name}_visual">
        <pose>{pose}</pose>
        <geometry>{box}</geometry>
        <material><diffuse>0.15 0.15 0.17 1</diffuse></material>
      </visual>
      <collision name="{bar.name}_collision">
        <pose>{pose}</pose>
        <geometry>{box}</geometry>
      </collision>""")
    gimbal = """
    <link name="{name}">""" + _MASSLESS + """</link>"""
    # The swing axes stop at 86 deg (never reached); the hook lets the trolley turn freely
    # about z, whole turns included (a limit there bounced the turning trolley back).
    swing_limit = """
        <limit><lower>-1.5</lower><upper>1.5</upper><effort>0</effort></limit>"""
    joint = """
    <joint name="{name}" type="revolute">
      <parent>{parent}</parent><child>{child}</child>
      <axis><xyz>{axis}</xyz>{limit}
        <dynamics><damping>0</damping></dynamics></axis>
    </joint>"""
    return f"""<?xml version="1.0"?>
<!-- Generated by drake_swing.math.trolley from trolley.yaml (`make models`); do not edit by hand.
     mass {mp.mass:.6f} kg, centre of mass {np.round(mp.p_BCm, 6).tolist()} m in B. -->
<sdf version="1.9">
  <model name="trolley">
    <link name="pivot">{_MASSLESS}</link>\
{gimbal.format(name="gimbal_x")}{gimbal.format(name="gimbal_y")}
    <link name="{TROLLEY_BODY}">
      <inertial>
        <pose>{_pose(mp.p_BCm, np.eye(3))}</pose>
        <mass>{mp.mass:.12g}</mass>
        <inertia>{inertia}</inertia>
      </inertial>{"".join(shapes)}
    </link>{joint.format(name=TROLLEY_JOINTS[0], parent="pivot", child="gimbal_x", axis="1 0 0",
                         limit=swing_limit)}\
{joint.format(name=TROLLEY_JOINTS[1], parent="gimbal_x", child="gimbal_y", axis="0 1 0",
              limit=swing_limit)}\
{joint.format(name=TROLLEY_JOINTS[2], parent="gimbal_y", child=TROLLEY_BODY, axis="0 0 1",
              limit="")}
  </model>
</sdf>
"""


def write_sdf(geometry_url: str = TROLLEY_GEOMETRY_URL, sdf_url: str = TROLLEY_SDF_URL) -> Path:
    path = resolve(sdf_url)
    path.write_text(to_sdf(load_geometry(geometry_url)))
    return path


@dataclass(frozen=True)
class TrolleyReach:
    """Where points of the trolley (in B) can be with the trolley turned to any yaw and its z
    axis tilted at most `max_tilt` (rad) from the vertical, as distances from fixed points.

    With R_WB = Rx(phi_x) Ry(phi_y) Rz(phi_z) the yaw acts first, so a point p_B keeps its
    distance L from the pivot and its angle gamma_0 from straight down under it. Rx Ry with B's
    z axis tilted by alpha is a rotation by alpha about a horizontal axis after one more yaw,
    which changes a direction's angle from straight down by at most alpha, and by exactly alpha
    for the yaw that puts the point in that rotation's plane. Over all yaws and tilts up to
    max_tilt the point sweeps the sphere's zone gamma in [gamma_0 - max_tilt, gamma_0 +
    max_tilt], a surface of revolution about the vertical through the pivot. In a point Q's
    meridian half-plane (r = horizontal distance from that vertical, h = height) the zone is
    the arc L (sin gamma, -cos gamma), and Q's distance to it is | |Q| - L | where Q's own angle
    lies within the arc, else the distance to the arc's nearer end. Each point's L, arc and
    arc ends are computed once here; `distance` takes many Q at once.
    """

    length: np.ndarray  # (N,) L of each point
    low: np.ndarray  # (N,) the arc's ends, angles from straight down
    high: np.ndarray
    ends: tuple[np.ndarray, ...]  # (r, -h) of the arc's two ends: L sin, L cos of low, high

    @classmethod
    def of(cls, points_B: np.ndarray, max_tilt: float) -> TrolleyReach:
        gamma0 = np.arctan2(np.hypot(points_B[:, 0], points_B[:, 1]), -points_B[:, 2])
        length = np.linalg.norm(points_B, axis=1)
        low = np.clip(gamma0 - max_tilt, 0.0, np.pi)
        high = np.clip(gamma0 + max_tilt, 0.0, np.pi)
        return cls(length, low, high, (length * np.sin(low), length * np.cos(low),
                                       length * np.sin(high), length * np.cos(high)))

    def distance(self, p_PQ: np.ndarray) -> np.ndarray:
        """(M,) least distance of each of the points Q fixed in W (M x 3, from the pivot, z
        up) to any place a trolley point can take."""
        p_PQ = np.atleast_2d(p_PQ)
        r_q, h_q = np.hypot(p_PQ[:, 0], p_PQ[:, 1])[:, None], p_PQ[:, 2][:, None]
        gamma_q = np.arctan2(r_q, -h_q)
        r_low, h_low, r_high, h_high = self.ends
        within = (gamma_q >= self.low) & (gamma_q <= self.high)
        d = np.where(within, np.abs(np.hypot(r_q, h_q) - self.length),
                     np.minimum(np.hypot(r_q - r_low, h_q + h_low),
                                np.hypot(r_q - r_high, h_q + h_high)))
        return d.min(axis=1)
