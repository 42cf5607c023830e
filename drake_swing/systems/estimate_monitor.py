"""The health of the estimate: may the robot act on it, or must it back off?

Checked at the robot rate from what the filter knows (the estimator's outputs) and, for the
clearance, from the measured robot and the model's current trolley state (the predictor's):

1. age: the newest frame behind the estimate was acquired at most `max_estimate_age_s` ago,
   and at most `max_estimate_age_at_hook_s` while the tube is at the hook (where 5. judges the
   clearance): there a prediction over a stale estimate drifts the tube towards a bar;
2. spread: every angle's posterior std is at most `max_angle_std_deg`;
3. ESS: the effective sample size is at least `min_ess_fraction` of the particles;
4. each camera's image: it delivered an image within `max_camera_gap_s`; its last
   `max_repeated_frames` images were not byte-identical (a sensor's noise never repeats: a
   repeated image is a frozen camera); and the eq. 29 score of the estimate in its image is at
   least `min_score_ratio` of its own running level (a slow average of its healthy scores, over
   `score_level_time_s`), so a camera whose view no longer matches the estimate is caught even
   while the filter stays confident; and no camera's own best fit among the particles beats the
   estimate by more than `max_disagreement` e-folds on average over `disagreement_time_s`
   (cameras that disagree, e.g. a calibration error, pull the estimate away from each one's best
   fit: the paper's experiments at 1024 x 768 stay below 1.26 e-folds, one camera 5 mm /
   0.3 deg off reaches 2.5 on the short runs of tests/test_safety.py);
5. clearance: while the mouth is within half the stand-off of the hook's tip or on the hook, the
   bore wall must clear the hook by at least `min_clearance_mm`, from the measured tube mouth
   in the trolley frame of the model: clearance = bore radius - the hook's half diagonal - the
   mouth's distance from the hook axis. It sees the robot's tracking error, not the estimate's
   (the camera checks do);
6. tracking: while the reference is within `tracking_range_m` of the hook's tip (the end of
   the approach, insertion, hold, unload), the tool is at most `max_tracking_error_mm` from
   where the program wants it now (the trajectory source's `X_WE_reference`, the reference at
   the current time in the model's trolley pose), from the measured joints: a robot that does
   not follow, e.g. a turned trolley asking for a pose it cannot reach, is caught before the
   tube is at the hook. Farther out a lag is no danger yet (the damped IK lags 20 mm passing
   the shoulder singularity early in envelope trial 5's approach, and recovers), and the check
   still sees it if it lasts until the reference comes within range.

A failed check is reported by the reason code of the first that fails (`REASONS`); the program
(drake_swing.systems.trajectory_source) holds, aborts and retreats on it.
"""

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from drake_swing.math.euler import rotation_xyz

REASONS = ("ok", "no estimate or a stale one", "posterior spread", "effective sample size",
           "a camera delivers no image", "a camera repeats its image", "a camera's image "
           "disagrees with the estimate", "predicted clearance to the hook",
           "the robot does not follow its reference")
_OK, _STALE, _SPREAD, _ESS, _GAP, _REPEAT, _SCORE, _CLEARANCE, _TRACKING = range(len(REASONS))
# The `health` output: [healthy, reason code, age, std, ESS, score ratio, clearance,
# disagreement, tracking error] (EstimateMonitor).
HEALTH_SIZE = 9
HEALTH_TRACKING_MM = 8  # the tracking error's entry


@dataclass
class SafetyConfig:
    """Thresholds of the estimate's health (module docstring) and of the program's reaction."""

    enabled: bool = True  # false: the paper's program, no go/no-go and no abort
    # Gaps: 30 % independent drops leave 5 frames in a row missing several times a minute and
    # 8 (a gap past 0.25 s) about once in 10 minutes of one camera (README "Safety").
    max_estimate_age_s: float = 0.3  # the camera latency plus the longest gap
    # ... and while the tube is at the hook (where the clearance is checked), where the
    # prediction's drift over a stale estimate is what comes nearest a bar: a latency spike of
    # 0.2 s with the tube on the hook (README "Safety"). A camera latency of 34 ms plus four
    # frame intervals; at the envelope's slowest cameras (50 ms) three frames missing in a row
    # in both cameras already pass it: with 30 % independent drops once in ~1400 frames, an
    # abort (and retry) about every 40 s spent at the hook.
    max_estimate_age_at_hook_s: float = 0.15
    max_angle_std_deg: float = 0.5  # converged on 1024 x 768 images: 0.05-0.15 deg
    min_ess_fraction: float = 0.005
    max_camera_gap_s: float = 0.25  # ~8 frames at 35 Hz
    max_repeated_frames: int = 2
    min_score_ratio: float = 0.5
    # e-folds of the likelihood, per camera, averaged over disagreement_time_s; the paper's
    # experiments on 1024 x 768 images stay below 1.26
    max_disagreement: float = 2.0
    disagreement_time_s: float = 0.5
    score_level_time_s: float = 2.0
    min_clearance_mm: float = 3.0
    # The tool at most this far from the program's reference now (measured joints against the
    # reference in the model's trolley pose). Loaded envelope trials stay within 2.3 mm of it in
    # step 4; envelope trial 21 of seed 0 (trolley turned 50-60 deg) was 86 mm off (rms) in
    # step 4 before the cameras' disagreement aborted it, fault trials retreated from the hook
    # with the robot 40 mm behind.
    max_tracking_error_mm: float = 20.0
    # ... while the reference is this close to the hook's tip: the approach's last 0.19 m (the
    # stand-off is 0.06 m), insertion, hold, unload.
    tracking_range_m: float = 0.25
    # No go this long after program.start_s: abort. Envelope trial 1 of seed 0 (its trolley
    # turning on its hook faces the robot again from 20.7 s) went at 21 s with 20 s and ended
    # in contact each time (the arm reaching round the turned trolley, the estimate lost its
    # yaw): a trolley that has not faced the robot for 10 s is not waited for.
    go_timeout_s: float = 10.0
    # Go (and retry) only while the home pose lies this far in front of the trolley's plane
    # (y_B <= -approach_front_m, the hooks reach y_B = -0.09 m) with the bore facing it: the
    # approach, a straight line in B to the stand-off T1, then cannot cross the frame
    # (drake_swing.systems.trajectory_source). A trolley turned on its hook can put it behind.
    approach_front_m: float = 0.12
    # Retreat this much faster than the program came in: out of the hook before an estimate gone
    # blind drifts (both cameras blacked out in the insertion, envelope trial 0 of seed 0: the
    # retreat's least clearance -0.02 mm, a touch, at 1, 2.2 mm at 3, 4.4 mm at 5).
    retreat_speed_factor: float = 5.0
    # The retreat's way out of the hook (T2 to the stand-off T1) this much faster than the
    # insertion. Faster is not safer everywhere (README "Safety", fault sweeps at 12): a
    # prediction stretched by late frames drifts less before the hook is out (the latency
    # spike's fault trial 0 of seed 0: least clearance 1.65 mm at 5, 3.64 mm at 12), but a
    # robot that already lags its reference falls further behind (blackout trial 2: 3.07 mm
    # at 5, 0.28 mm at 12; 30 %-drops trial 2: 3.42 and 0.91 mm).
    exit_speed_factor: float = 5.0
    # Back in front of the trolley, the retreat goes home only once the way there cannot cross
    # the trolley (approach_front_m's check), waiting this long at most, then goes anyway.
    home_wait_s: float = 10.0
    # The way home round the trolley (drake_swing.systems.trajectory_source): taken as soon as
    # the tube, along the whole way, keeps reach_margin_m from wherever a bar can be with the
    # trolley turned any way and tilted up to reach_tilt_deg (the envelope's trolleys: rest
    # tilts up to 13 deg and swings up to 10 deg about them), at home_speed_m_s on average.
    # The margin: the tube's 20 mm outer radius, the bar's 5.7 mm half diagonal and 14 mm.
    reach_tilt_deg: float = 25.0
    reach_margin_m: float = 0.04
    home_speed_m_s: float = 0.2
    # After a retreat, the program starts again when the estimate has been healthy for
    # retry_healthy_s at home, at most max_retries times, within go_timeout_s of reaching home.
    max_retries: int = 1
    retry_healthy_s: float = 1.0

    def validate(self) -> None:
        """Raises ValueError starting with the name of the first bad field."""
        for name in ("max_estimate_age_s", "max_estimate_age_at_hook_s", "max_angle_std_deg",
                     "max_camera_gap_s",
                     "max_disagreement", "disagreement_time_s",
                     "score_level_time_s", "go_timeout_s", "retreat_speed_factor",
                     "exit_speed_factor",
                     "retry_healthy_s", "approach_front_m", "home_wait_s",
                     "max_tracking_error_mm", "tracking_range_m", "reach_tilt_deg",
                     "reach_margin_m", "home_speed_m_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value!r}: must be > 0")
        for name in ("min_ess_fraction", "min_score_ratio"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 <= value < 1):
                raise ValueError(f"{name} = {value!r}: must be in [0, 1)")
        if not (np.isfinite(self.min_clearance_mm) and self.min_clearance_mm >= 0):
            raise ValueError(f"min_clearance_mm = {self.min_clearance_mm!r}: must be >= 0 mm")
        if isinstance(self.max_retries, bool) or self.max_retries < 0:
            raise ValueError(f"max_retries = {self.max_retries!r}: must be an integer >= 0")
        if isinstance(self.max_repeated_frames, bool) or self.max_repeated_frames < 1:
            raise ValueError(f"max_repeated_frames = {self.max_repeated_frames!r}: must be an "
                             "integer >= 1")


# The mouth is at the hook only this close to the hook's axis: the tube's 20 mm outer radius,
# the hook's 5.7 mm half diagonal and 24 mm more. Envelope trial 1 of seed 0 with the trolley
# turned 54 deg had the robot's home within the hook's axial range 0.5 m to its side, and the
# check's "clearance" of -493 mm held the go back for good.
AT_HOOK_RADIUS_M = 0.05


@dataclass(frozen=True)
class HookClearance:
    """What the clearance check needs: the hook in B and the bore around it."""

    q_B: np.ndarray  # hook tip in B
    z_B: np.ndarray  # unit axis from the tip to the root (the bore's axis when loading)
    length_m: float
    bore_radius_m: float
    hook_half_diagonal_m: float
    standoff_m: float  # the mouth is "at the hook" from this far in front of the tip


class EstimateMonitor(LeafSystem):
    """Health of the estimate at the robot rate (module docstring).

    .. pydrake_system::

        name: EstimateMonitor
        input_ports:
        - t_hat
        - spread
        - ess
        - camera_health
        - x_now
        - q_measured
        - X_WE_reference
        output_ports:
        - health

    ``t_hat``, ``spread``, ``ess`` and ``camera_health`` are the estimator's outputs, ``x_now``
    the predictor's current trolley state, ``q_measured`` (6) the robot's joints,
    ``X_WE_reference`` (RigidTransform) the trajectory source's reference at the current time
    (unconnected: no tracking check). ``health`` (HEALTH_SIZE = 9) = [healthy (1/0), reason code
    (`REASONS`), estimate age s, largest angle std deg, ESS fraction, lowest camera score ratio,
    clearance mm (inf: hook not at the bore), largest camera disagreement in e-folds (averaged),
    tracking error mm (NaN: no reference)].
    """

    def __init__(self, config: SafetyConfig, num_particles: int, num_cameras: int,
                 period_s: float, p_WP: np.ndarray, control_plant: MultibodyPlant,
                 tool_frame: str, hook: HookClearance) -> None:
        super().__init__()
        self._config, self._n, self._cameras = config, num_particles, num_cameras
        self._period, self._p_WP, self._hook = period_s, np.asarray(p_WP, float), hook
        self._plant = control_plant
        self._plant_context = control_plant.CreateDefaultContext()
        self._tool = control_plant.GetFrameByName(tool_frame)
        for name, size in (("t_hat", 1), ("spread", 6), ("ess", 1),
                           ("camera_health", 3 * num_cameras), ("x_now", 6),
                           ("q_measured", 6)):
            self.DeclareVectorInputPort(name, size)
        self._reference = self.DeclareAbstractInputPort(
            "X_WE_reference", AbstractValue.Make(RigidTransform()))
        # [running score level per camera (NaN: none yet), last image time per camera, t_hat
        # of the last frame taken in, health (HEALTH_SIZE), running disagreement per camera].
        c = num_cameras
        self._state = self.DeclareDiscreteState(
            np.r_[np.full(c, np.nan), np.full(c, np.nan), np.nan, 0.0, _STALE,
                  np.full(HEALTH_SIZE - 2, np.nan), np.full(c, np.nan)])
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("health", HEALTH_SIZE, self._calc_health,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _split(self, s: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        c = self._cameras
        h = 2 * c + 1 + HEALTH_SIZE
        return s[:c], s[c:2 * c], float(s[2 * c]), s[2 * c + 1:h], s[h:]

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        level, last_image, t_seen, _, mean_disagreement = self._split(
            context.get_discrete_state(0).value())
        level, last_image = level.copy(), last_image.copy()
        mean_disagreement = mean_disagreement.copy()
        t = context.get_time()
        t_hat = float(self.get_input_port(0).Eval(context)[0])
        camera = self.get_input_port(3).Eval(context)
        c = self._cameras
        score, repeats, disagreement = camera[:c], camera[c:2 * c], camera[2 * c:]
        new_frame = np.isfinite(t_hat) and not t_hat == t_seen
        ratio = np.where(level > 0, score / np.where(level > 0, level, 1.0), np.nan)
        if new_frame:
            seen = np.isfinite(score)
            last_image[seen] = t_hat
            dt = t_hat - t_seen if np.isfinite(t_seen) else 0.0
            b = min(1.0, dt / self._config.disagreement_time_s)
            fresh = np.isfinite(disagreement)
            mean_disagreement[fresh] = np.where(
                np.isnan(mean_disagreement[fresh]), disagreement[fresh],
                mean_disagreement[fresh] + b * (disagreement[fresh] - mean_disagreement[fresh]))
        health = self._check(context, t, t_hat, ratio, repeats, mean_disagreement, last_image)
        if new_frame and health[0]:
            # The running level follows the healthy frames only, so a fault cannot become
            # the new normal.
            a = min(1.0, (t_hat - (t_seen if np.isfinite(t_seen) else t_hat) + 1e-3)
                    / self._config.score_level_time_s)
            seen = np.isfinite(score)
            level[seen] = np.where(np.isnan(level[seen]), score[seen],
                                   level[seen] + a * (score[seen] - level[seen]))
        if new_frame:
            t_seen = t_hat
        discrete_state.set_value(0, np.concatenate((level, last_image, [t_seen], health,
                                                     mean_disagreement)))

    def _check(self, context: Context, t: float, t_hat: float, ratio: np.ndarray,
               repeats: np.ndarray, disagreement: np.ndarray, last_image: np.ndarray
               ) -> np.ndarray:
        c = self._config
        age = t - t_hat if np.isfinite(t_hat) else np.inf
        spread = self.get_input_port(1).Eval(context)
        std_deg = float(np.degrees(np.max(spread[:3]))) if np.all(np.isfinite(spread[:3])) \
            else np.inf
        ess = float(self.get_input_port(2).Eval(context)[0]) / self._n
        lowest = float(np.nanmin(ratio)) if np.any(np.isfinite(ratio)) else np.nan
        p_WE = self._measured_p_WE(context)
        R_WB = rotation_xyz(self.get_input_port(4).Eval(context)[:3])  # the model's B now
        clearance = self._clearance_mm(R_WB, p_WE)
        tracking, near = self._tracking_error_mm(context, R_WB, p_WE)
        gap = np.max(t - np.where(np.isnan(last_image), -np.inf, last_image))
        # Averaged over disagreement_time_s: single frames of a true calibration reach values
        # that a biased one averages.
        worst = float(np.nanmax(disagreement)) if np.any(np.isfinite(disagreement)) else np.nan
        values = [age, std_deg, ess, lowest, clearance, worst, tracking]
        # At the hook (where the clearance is judged) the stricter age limit too.
        max_age = min(c.max_estimate_age_s, c.max_estimate_age_at_hook_s) \
            if np.isfinite(clearance) else c.max_estimate_age_s
        checks = [(age <= max_age, _STALE),
                  (std_deg <= c.max_angle_std_deg, _SPREAD),
                  (not ess < c.min_ess_fraction, _ESS),
                  (gap <= c.max_camera_gap_s, _GAP),
                  (np.all(repeats < c.max_repeated_frames), _REPEAT),
                  (not lowest < c.min_score_ratio, _SCORE),
                  (not worst > c.max_disagreement, _SCORE),
                  (not clearance < c.min_clearance_mm, _CLEARANCE),
                  (not (near and tracking > c.max_tracking_error_mm), _TRACKING)]
        failed = next((code for ok, code in checks if not ok), _OK)
        return np.concatenate(((float(failed == _OK), failed), values))

    def _measured_p_WE(self, context: Context) -> np.ndarray:
        """The tube's mouth in W from the measured joints."""
        self._plant.SetPositions(self._plant_context, self.get_input_port(5).Eval(context))
        return self._tool.CalcPoseInWorld(self._plant_context).translation()

    def _tracking_error_mm(self, context: Context, R_WB: np.ndarray, p_WE: np.ndarray
                           ) -> tuple[float, bool]:
        """The mouth's distance from the program's reference now, mm (NaN: no reference), and
        whether the reference is within tracking_range_m of the hook's tip (in the model's B)."""
        if not self._reference.HasValue(context):
            return float("nan"), False
        p_WE_ref = self._reference.Eval(context).translation()
        p_BE_ref = self._p_BW(R_WB, p_WE_ref)
        near = bool(np.linalg.norm(p_BE_ref - self._hook.q_B) <= self._config.tracking_range_m)
        return 1e3 * float(np.linalg.norm(p_WE - p_WE_ref)), near

    def _p_BW(self, R_WB: np.ndarray, p_W: np.ndarray) -> np.ndarray:
        """A point of W in the model's trolley frame B (at R_WB)."""
        return R_WB.T @ (p_W - self._p_WP)

    def _clearance_mm(self, R_WB: np.ndarray, p_WE: np.ndarray) -> float:
        """Bore wall to hook, mm, from the measured mouth in the model's trolley frame."""
        h = self._hook
        d = self._p_BW(R_WB, p_WE) - h.q_B
        axial = float(d @ h.z_B)
        if axial < -0.5 * h.standoff_m or axial > h.length_m:
            # Not at the hook: the approach ends at T1 (the stand-off in front of the tip),
            # where the tube need not be on the hook's axis yet.
            return np.inf
        lateral = float(np.linalg.norm(d - axial * h.z_B))
        if lateral > AT_HOOK_RADIUS_M:
            return np.inf  # beside the hook, not on it (a turned trolley can put home here)
        return 1e3 * (h.bore_radius_m - h.hook_half_diagonal_m - lateral)

    def _calc_health(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._split(context.get_discrete_state(0).value())[3])


def describe(health: np.ndarray) -> str:
    """A one-line account of a `health` vector, e.g. for an abort reason."""
    code = int(health[1])
    age, std_deg, ess, ratio, clearance, worst, tracking = health[2:HEALTH_SIZE]
    detail = {_STALE: f"estimate age {age:.3f} s", _SPREAD: f"angle std {std_deg:.3f} deg",
              _ESS: f"ESS {100 * ess:.2f} % of the particles",
              _SCORE: f"camera score ratio {ratio:.2f}, disagreement {worst:.1f} e-folds",
              _CLEARANCE: f"clearance {clearance:.2f} mm",
              _TRACKING: f"tool {tracking:.1f} mm from it"}.get(code, "")
    return REASONS[code] + (f" ({detail})" if detail else "")
