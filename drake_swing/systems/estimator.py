"""The state and parameter estimator of Figure 3: a particle filter on camera frames.

One filter step per new camera frame (eq. 1-10, 29-31), at the camera rate whatever its jitter:

- the frame interval dt_k is the difference of the *acquisition* stamps of the frames, so the
  pendulum transition (drake_swing.estimation.transition) spans exactly the time between the images;
- the weights come from the eq. 29 contrast of both images (drake_swing.estimation.observation); a
camera
  that dropped its image contributes nothing, and a frame with no image only propagates;
- an image that repeats its camera's previous one (a frozen camera: a sensor's noise never
  repeats) is not fused either: it would pull the estimate back to where the trolley was when
  the camera froze (a 2 s freeze of one camera during insertion drove the tube 12 mm off and
  into the hook before); it still counts as a repeat for the health of the estimate;
- theta follows the online gradient ascent of eq. 7 on the particle score (eq. 9-10,
  drake_swing.estimation.smc) until `cutoff_s`; frames acquired later leave it frozen (theta3,
  theta4 after `dynamics_learning_s` more: "The dynamics after the cut-off");
- the output is the posterior mean x_hat_k (eq. 31), theta_k, the acquisition time t_k of the
  frame used, the effective sample size and the posterior spread.

Initialisation (not in the paper). A trolley seen for the first time may hang several degrees
off; a prior wide enough for that puts few particles within the likelihood's ~0.1 deg width.
The first frame is therefore used for an annealed search: `init_rounds` times the particles are
weighted with a likelihood tempered by 2^(rounds - r), resampled, and the angles jittered with a
spread halving each round; the rates keep their prior (a single image has no rate information).
The filter then starts from this cloud with uniform weights.

Acquisition (not in the paper; drake_swing.estimation.rest_tilt). For the first `acquisition_s`
of frames the filter tracks with the rate noise `acquisition_rate_noise_deg_s`, large enough
for any rest tilt the envelope's loads cause, and theta frozen; the swing it sees gives the rest
tilt (rest_tilt A1), which becomes theta1, theta2 (theta3, theta4 keep their start). Then the
score vectors restart at zero from that theta, the rate noise drops to `rate_noise_deg_s` and
the ascent of eq. 7 refines theta until `cutoff_s`. `acquisition_s: 0` is the paper's start
(theta from `theta_initial`).

The cut-off (eq. 7's theta1, theta2 frozen at `cutoff_s`; the mean of the last iterates not in the
paper). With the preconditioned ascent's forgetting window of ~3 s the theta1, theta2 iterates
do not settle on a value: they scatter about it by 0.02-0.19 deg (std over the last 2.5 s before
the cut-off in the 30 envelope trials with the robot at home, `benchmarks/estimator_alone.py`),
and the paper's last iterate is one draw of that scatter. theta1, theta2 are therefore frozen
at the mean of their iterates over the last `theta_average_s` (2.5 s: a swing period or more,
so the swing's own period averages out); theta3 and theta4, still converging, go on from their
last iterate (below). The mean is over the learning frames (after the acquisition) acquired within
`theta_average_s` before the cut-off, one iterate per processed frame: a learning period shorter
than the window gives the mean of all its iterates. It applies from the first frame after the
cut-off, so a program that starts at the cut-off runs its first frame interval (more with the
background step) on the last iterate. 0 s is the paper's.

The dynamics after the cut-off (not in the paper). theta3 and theta4 set the swing's
frequencies, which the prediction over a late frame lives on; they are identified over swing
periods, not frames, and at a 10 s cut-off are still converging (the learned swing frequency up
to 10 % off in the envelope's trials, benchmarks/swing_frequency.py). With
`dynamics_learning_s` > 0 they keep the eq. 7 ascent for that long after the cut-off with
theta1, theta2 held (smc.OnlineGradient.free: the natural gradient with them fixed). theta1,
theta2 stay at the mean the cut-off froze them at (at the acquisition's tilt if the
acquisition outlasts the cut-off): their iterates scatter (above), and that scatter would come
back into the tracking. 0 s is the paper's.

Randomness: step k draws from a generator seeded with (random_seed, stream, k), so the Context
holds no random-number state and a run is reproducible.

In the background (`background=True`: drake_swing.apps.run with cameras in real time, live or
the dry run's simulated rig; a replay polls, so that it stays deterministic). A
filter step takes 6-20 ms at 1024 x 768; in the poll it delays the 125 Hz control cycle that
takes the frame (one late cycle per frame, README "Live run"). In the background the poll hands
the step to a worker thread and goes on; a later poll puts its result into the Context. The
step is the same pure function of the Context's state and the frame (`estimator_step`), so the
estimates are those of the polled filter, each published later by its compute time, as a real
estimator's are (t_hat still says which frame it is). At most one step runs: a frame that
arrives meanwhile waits, and only the newest waiting frame is taken (the others count as
skipped, as for a slow poll). A result is used only by the Context whose state it started
from. The numba kernels release the GIL, so the control thread runs while one works; the worker
runs just below the control thread's real-time priority (`_below`).
"""

import functools
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numba
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, EventStatus, LeafSystem, State

from drake_swing.estimation import rest_tilt, rigid_pendulum, score_kernels, smc
from drake_swing.estimation.dynamics import PORT_SIZE, TrolleyDynamics, default_trolley
from drake_swing.estimation.observation import ObservationConfig, ObservationModel, log_likelihood
from drake_swing.estimation.transition import PendulumTransition, TrolleyModel
from drake_swing.math.pinhole import PinholeCamera
from drake_swing.math.trolley import MassProperties
from drake_swing.systems.camera_source import CameraFrame
from drake_swing.systems.context_value import ContextValue, write_if_changed

NOMINAL_FRAME_S = 1.0 / 35.0  # the interval over which rate_noise_deg_s is specified
LOAD_MARGIN_M = 0.1  # a load's centre may lie this far outside the trolley's bars (its size)
_STREAM = 0xE57


@dataclass
class CameraErrorConfig:
    """A calibration error: the estimator's model of camera `camera` moved off the true camera.

    The model's optical centre is shifted by p_error_m (in W) and its frame turned by
    rpy_error_deg (roll, pitch, yaw about the camera's own axes: R_WC' = R_WC R(rpy)).
    """

    camera: str = ""
    p_error_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_error_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class EstimatorConfig:
    """The particle-filter state and parameter estimator (module docstring); product defaults."""

    num_particles: int = 1000
    # The trolley model (drake_swing.estimation.dynamics): "rigid_body" (the trolley's own
    # inertia plus an unknown load, theta4 = the load's mass fraction;
    # drake_swing.estimation.rigid_pendulum) or "point_mass" (the paper's eq. 13, theta = CoM
    # offsets and equivalent length). The rigid body is the default: it follows the trolley's
    # turning on its hook, and it is as accurate on the paper's experiments (README).
    model: str = "rigid_body"
    score: str = "marginal"  # "marginal": the O(N^2) score of eq. 10; "path": the O(N) one
    resample_threshold: float = 0.5  # resample when ESS < threshold * N
    # per frame, for F_d and its sensitivity; None: the model's own (point mass 4, rigid body 2,
    # 1e-8 rad from the exact flow in a frame: benchmarks/bench_pendulum.py --rigid)
    rk4_substeps: int | None = None
    # sigma_a over 1/35 s (eq. 16), as white acceleration noise (drake_swing.estimation.transition)
    # The keys below that default to None take the model's own value (MODEL_DEFAULTS).
    rate_noise_deg_s: list[float] | None = None
    prior_angles_std_deg: list[float] | None = None
    prior_rates_std_deg_s: list[float] | None = None
    init_rounds: int = 6  # annealed search rounds on the first frame
    # Acquisition (module docstring): this long from the first frame, track with this rate
    # noise and theta frozen, then set theta1, theta2 to the rest tilt seen. At least one swing
    # period (the loaded trolley's are 1.6-2.0 s); 0 s: start from theta_initial (the paper).
    acquisition_s: float = 2.5
    acquisition_rate_noise_deg_s: list[float] = field(default_factory=lambda: [8.0, 8.0, 8.0])
    theta_initial: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.70])  # deg, deg, m
    # diag of Gamma (eq. 7, 8): rad^2, rad^2, m^2
    gain: list[float] | None = None
    gain_decay: float = 0.0  # Gamma_k = Gamma k^-decay (0: the paper's constant gain)
    # Fisher-preconditioned ascent (smc.OnlineGradient.preconditioned): Gamma_k = (Gamma^-1 +
    # F_k)^-1, F_k the running information of the score increments, forgetting per frame.
    preconditioned: bool | None = None
    information_forgetting: float = 0.99
    # theta3 is bounded by the trolley's size (pivot to bottom bar: 1.2 m); at rest it is not
    # identifiable and would drift (paper 5.3), slowing theta1, theta2. theta1, theta2: 5 kg at
    # an upper corner of the frame tilts the rest pose 28 deg (the envelope's loads reach it).
    theta_min: list[float] = field(default_factory=lambda: [-35.0, -35.0, 0.3])  # deg, deg, m
    theta_max: list[float] = field(default_factory=lambda: [35.0, 35.0, 1.3])
    # rigid_body only: theta4, the load's share of the total mass, its start, bounds, gain (eq. 7).
    # Bounded away from 0: a centre of mass off the empty trolley's needs a load, and a small one
    # far away (rigid_pendulum R2); 0.8 is 11 kg on the 2.8 kg trolley.
    load_fraction_initial: float = 0.1
    load_fraction_min: float = 0.01
    load_fraction_max: float = 0.8
    load_fraction_gain: float = 4.0e-3
    # theta1, theta2 are frozen for frames acquired after this time (eq. 7), theta3, theta4
    # after dynamics_learning_s more
    cutoff_s: float = 10.0
    # theta1, theta2 frozen at the cut-off as the mean of their iterates over this long before
    # it (module docstring, "The cut-off"); 0: the last iterate (the paper).
    theta_average_s: float = 2.5
    # theta3 (and theta4) keep learning this long after the cut-off, theta1, theta2 frozen
    # (module docstring, "The dynamics after the cut-off"): to 70 s with the go at 10 s; the
    # sweeps' runs last up to 70.7 s (envelope) and 74.7 s (faults), so a late retry's last
    # seconds of unload run on the theta of 70 s; 0: all frozen, the paper.
    dynamics_learning_s: float = 60.0
    observation: ObservationConfig = field(default_factory=ObservationConfig)  # eq. 29
    camera_file: str = ""  # calibration from `drake-swing calibrate` ("": the ideal cameras)
    # Errors applied to the estimator's camera models (the ideal ones or camera_file's), e.g.
    # to test robustness to a calibration 1 mm / 0.05 deg off; empty: none.
    camera_errors: list[CameraErrorConfig] = field(default_factory=list)


# Each model's own values of the EstimatorConfig keys left None. The point mass keeps the
# values tuned on the paper's experiments. The rigid body predicts the turning, so its yaw has
# the noise and prior of the other axes (the trolley turns tens of degrees in a two-axis
# swing); it takes twice the rate noise (an initial theta off by a 10 deg rest tilt puts ~4
# deg/s per frame of model error on the rates before it is learned), the gains scaled by the
# fourfold noise variance (the score scales with Q^-1), and the preconditioned ascent (its
# theta3, theta4 are strongly correlated: tests/test_rigid_pendulum.py, identifiability).
MODEL_DEFAULTS: dict[str, dict[str, object]] = {
    "point_mass": {"rate_noise_deg_s": [1.0, 1.0, 0.3], "prior_angles_std_deg": [10.0, 10.0, 3.0],
                   "prior_rates_std_deg_s": [10.0, 10.0, 3.0], "gain": [1.0e-4, 1.0e-4, 1.0e-2],
                   "preconditioned": False},
    "rigid_body": {"rate_noise_deg_s": [2.0, 2.0, 2.0],
                   "prior_angles_std_deg": [10.0, 10.0, 15.0],
                   "prior_rates_std_deg_s": [10.0, 10.0, 10.0], "gain": [4.0e-4, 4.0e-4, 4.0e-3],
                   "preconditioned": True},
}


def with_model_defaults(config: EstimatorConfig) -> EstimatorConfig:
    """`config` with each key left None set to its model's value (MODEL_DEFAULTS)."""
    own = MODEL_DEFAULTS[config.model]
    return replace(config, **{k: v for k, v in own.items() if getattr(config, k) is None})


@dataclass(frozen=True)
class EstimatorSetup:
    """Everything fixed about an estimator: its configuration and the station it looks at."""

    config: EstimatorConfig
    observation: ObservationModel
    random_seed: int
    dynamics: TrolleyDynamics
    # rigid_body: where a load can hang, the trolley's bounding box in B grown by LOAD_MARGIN_M
    load_box: tuple[np.ndarray, np.ndarray] | None = None

    @staticmethod
    def create(config: EstimatorConfig, segments_B: np.ndarray, p_WP: np.ndarray,
               cameras: list[PinholeCamera], random_seed: int,
               trolley: MassProperties | None = None) -> "EstimatorSetup":
        """`trolley`: the empty trolley's mass properties (rigid_body; default: the station's).
        Keys of `config` left None take the model's values (MODEL_DEFAULTS)."""
        config = with_model_defaults(config)
        dynamics = TrolleyDynamics(config.model, default_trolley() if trolley is None
                                   else trolley)
        points = np.asarray(segments_B, dtype=float).reshape(-1, 3)
        box = (points.min(0) - LOAD_MARGIN_M, points.max(0) + LOAD_MARGIN_M)
        return EstimatorSetup(config, ObservationModel(segments_B, p_WP, cameras,
                                                       config.observation), random_seed,
                              dynamics, box)

    @property
    def rigid(self) -> bool:
        return self.dynamics.model == "rigid_body"

    def q(self, acquiring: bool = False) -> np.ndarray:
        """Spectral densities of the acceleration noise, rad^2/s^3
        (drake_swing.estimation.transition), of the acquisition or of tracking."""
        c = self.config
        noise = c.acquisition_rate_noise_deg_s if acquiring else c.rate_noise_deg_s
        return np.radians(noise) ** 2 / NOMINAL_FRAME_S

    @property
    def theta_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        to_si = np.array([np.pi / 180, np.pi / 180, 1.0])
        lower, upper = np.asarray(c.theta_min) * to_si, np.asarray(c.theta_max) * to_si
        if self.rigid:
            return np.r_[lower, c.load_fraction_min], np.r_[upper, c.load_fraction_max]
        return lower, upper

    @property
    def theta_initial(self) -> np.ndarray:
        c = self.config.theta_initial
        theta = np.array([np.radians(c[0]), np.radians(c[1]), c[2]])
        return np.r_[theta, self.config.load_fraction_initial] if self.rigid else theta

    @property
    def gain(self) -> np.ndarray:
        """diag Gamma of eq. 7 for the model's theta."""
        g = np.asarray(self.config.gain, dtype=float)
        return np.r_[g, self.config.load_fraction_gain] if self.rigid else g

    def rng(self, k: int) -> np.random.Generator:
        return np.random.default_rng([self.random_seed, _STREAM, k])

    def model(self, dt: float, acquiring: bool = False) -> TrolleyModel:
        """One step's model; its `observe` keeps what it scored (`_Observe`)."""
        substeps = self.config.rk4_substeps or self.dynamics.default_substeps
        return TrolleyModel(PendulumTransition(dt, self.q(acquiring), substeps, self.dynamics),
                            _Observe(self.observation))

    @functools.cached_property
    def ascent(self) -> smc.OnlineGradient:
        lower, upper = self.theta_bounds
        return smc.OnlineGradient(np.diag(self.gain), lower=lower, upper=upper,
                                  decay=self.config.gain_decay,
                                  preconditioned=self.config.preconditioned,
                                  forgetting=self.config.information_forgetting,
                                  project=self._keep_load_on_trolley if self.rigid else None)

    @functools.cached_property
    def dynamics_ascent(self) -> smc.OnlineGradient:
        """eq. 7 on theta3 (and theta4) alone, theta1, theta2 held: after the cut-off."""
        free = np.arange(self.gain.size) >= 2
        return replace(self.ascent, free=free)

    def with_angles(self, theta: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """theta with theta1, theta2 set to `angles`, within the ascent's bounds (a value the
        ascent accepts) and (rigid_body) with the load on the trolley."""
        lower, upper = self.theta_bounds
        placed = np.array(theta, dtype=float)
        placed[:2] = angles
        placed = np.clip(placed, lower, upper)
        return self._keep_load_on_trolley(placed) if self.rigid else placed

    def _keep_load_on_trolley(self, theta: np.ndarray) -> np.ndarray:
        """theta4 raised to where the load (rigid_pendulum R2) hangs within `load_box`."""
        low = rigid_pendulum.min_load_fraction(theta, self.dynamics.trolley.p_BCm,
                                               *self.load_box)
        if theta[3] >= low:
            return theta
        return np.r_[theta[:3], min(low, self.config.load_fraction_max)]


class _Observe:
    """log g of eq. 29 for one step's model, keeping each camera's own contrast of the particles
    it scored: camera_health takes a subsample's from there instead of scoring it again one
    camera at a time (the same numbers, observation.ObservationModel.contrast_by_camera). A
    model is made per step, so what it keeps is that step's."""

    def __init__(self, observation: ObservationModel) -> None:
        self._observation = observation
        # (particles, images, camera_score (C, N), camera_visible (C, N)) of the last call
        self.scored: tuple[np.ndarray, tuple, np.ndarray, np.ndarray] | None = None

    def __call__(self, x: np.ndarray, images: tuple[np.ndarray | None, ...]) -> np.ndarray:
        score, visible, own, seen = self._observation.contrast_by_camera(x[:, :3], images)
        self.scored = (x, images, own, seen)
        return log_likelihood(score, visible, self._observation.config)


@dataclass(frozen=True)
class EstimatorState(ContextValue):
    """The estimator's abstract state (immutable, so Drake's copies are free)."""

    filter: smc.FilterState | None = None
    last_seq: int = -1
    t_frame: float = np.nan  # acquisition time of the frame behind the current estimate
    x_hat: np.ndarray = field(default_factory=lambda: np.zeros(6))
    spread: np.ndarray = field(default_factory=lambda: np.full(6, np.nan))
    ess: float = np.nan
    processed: int = 0
    skipped: int = 0  # frames delivered while the estimator was busy with older ones
    compute_ms: float = np.nan  # wall-clock time of the last step (diagnostic)
    # Per camera, for the health of the estimate (drake_swing.systems.estimate_monitor): the
    # eq. 29 score of x_hat in the camera's own image (NaN without one), how many frames in a
    # row delivered exactly the previous image (a real sensor's noise never repeats), and the
    # camera's previous image.
    camera_score: tuple[float, ...] = ()
    camera_repeats: tuple[int, ...] = ()
    # How much better than x_hat the best of a subsample of the particles fits each camera's
    # image alone, in e-folds of the likelihood: cameras that disagree (a calibration error)
    # pull the estimate away from each one's own best fit.
    camera_disagreement: tuple[float, ...] = ()
    camera_images: tuple[np.ndarray | None, ...] = ()
    # Acquisition (module docstring): the extremes of the swing seen so far, and whether the
    # acquisition is still running.
    rest: rest_tilt.RestWindow | None = None
    acquiring: bool = False
    # The cut-off (module docstring): the sum and number of the theta1, theta2 iterates within
    # theta_average_s before it, until their mean replaces the last iterate (then 0 again).
    theta_sum: np.ndarray = field(default_factory=lambda: np.zeros(2))
    theta_count: int = 0



def initialise(setup: EstimatorSetup, images: tuple[np.ndarray | None, ...]) -> smc.FilterState:
    """The annealed first-frame search (module docstring)."""
    c = setup.config
    rng = setup.rng(0)
    n = c.num_particles
    angles_std = np.radians(c.prior_angles_std_deg)
    x = np.zeros((n, 6))
    x[:, :3] = rng.normal(0.0, angles_std, (n, 3))
    x[:, 3:] = rng.normal(0.0, np.radians(c.prior_rates_std_deg_s), (n, 3))
    if any(image is not None for image in images):
        for r in range(c.init_rounds):
            log_g = setup.observation.log_likelihood(x[:, :3], images)
            log_g = log_g / 2.0 ** (c.init_rounds - 1 - r)
            w = np.exp(log_g - log_g.max())
            x = x[smc.systematic_resample(w, rng)]
            x[:, :3] += rng.normal(0.0, angles_std * 0.5 ** (r + 1), (n, 3))
    return smc.initial_state(x, setup.theta_initial)


def estimator_step(setup: EstimatorSetup, state: EstimatorState, frame: CameraFrame
                   ) -> EstimatorState:
    """One filter step on a new frame; pure apart from the wall-clock diagnostic."""
    start = time.perf_counter()
    skipped = state.skipped + max(0, frame.seq - state.last_seq - 1) if state.last_seq >= 0 \
        else state.skipped
    repeated = _repeated(state, frame.images)
    images = setup.observation.prepare(tuple(None if same else image for image, same
                                             in zip(frame.images, repeated, strict=True)))
    acquiring = state.acquiring
    scored = None  # each camera's contrast of the new particles, if the step has it
    if state.filter is None:
        filt = initialise(setup, images)
        info_mean, info_cov, ess = (np.mean(filt.particles, 0), np.cov(filt.particles.T),
                                    float(filt.particles.shape[0]))
        acquiring = setup.config.acquisition_s > 0
    else:
        dt = frame.t_acquired - state.t_frame
        if not dt > 0:
            raise ValueError(f"estimator: frame {frame.seq} acquired at {frame.t_acquired} s is "
                             f"not after the previous one ({state.t_frame} s)")
        learning = not acquiring and frame.t_acquired <= setup.config.cutoff_s
        if not learning and not acquiring and state.theta_count:
            state = _freeze_theta(setup, state)
        cfg = smc.FilterConfig(resample_threshold=setup.config.resample_threshold,
                               score=setup.config.score)
        model = setup.model(dt, acquiring)
        filt, info = smc.filter_step(state.filter, images, model, setup.rng(frame.seq + 1), cfg,
                                     _ascent(setup, acquiring, learning, frame.t_acquired))
        scored = model.observe.scored
        info_mean, info_cov, ess = info.mean, info.covariance, info.ess_updated
        if learning and frame.t_acquired > setup.config.cutoff_s - setup.config.theta_average_s:
            state = replace(state, theta_sum=state.theta_sum + filt.theta[:2],
                            theta_count=state.theta_count + 1)
    rest = state.rest
    if acquiring:
        filt, rest, acquiring = _acquire(setup, filt, rest, frame.t_acquired, info_mean)
    score, repeats, disagreement = camera_health(setup, state, frame, images, repeated,
                                                 info_mean, filt.particles, scored)
    return replace(state, filter=filt, rest=rest, acquiring=acquiring, last_seq=frame.seq,
                   t_frame=frame.t_acquired,
                   x_hat=info_mean, spread=np.sqrt(np.diag(info_cov)), ess=ess,
                   processed=state.processed + 1, skipped=skipped,
                   compute_ms=1e3 * (time.perf_counter() - start), camera_score=score,
                   camera_repeats=repeats, camera_disagreement=disagreement,
                   camera_images=tuple(frame.images))


def _ascent(setup: EstimatorSetup, acquiring: bool, learning: bool, t_s: float
            ) -> smc.OnlineGradient | None:
    """eq. 7 for a frame acquired at t_s: all of theta while `learning` (until the cut-off),
    then theta3 (and theta4) for dynamics_learning_s, then none; none in the acquisition."""
    if learning:
        return setup.ascent
    if acquiring or t_s > setup.config.cutoff_s + setup.config.dynamics_learning_s:
        return None
    return setup.dynamics_ascent


def _freeze_theta(setup: EstimatorSetup, state: EstimatorState) -> EstimatorState:
    """At the first frame after the cut-off: theta1, theta2 become the mean of their iterates
    within theta_average_s before it, kept on the trolley; the sum is spent."""
    # Within the bounds: the mean of iterates on a bound can round past it, which the ascent
    # after the cut-off (dynamics_learning_s) would refuse.
    theta = setup.with_angles(state.filter.theta, state.theta_sum / state.theta_count)
    return replace(state, filter=replace(state.filter, theta=theta), theta_sum=np.zeros(2),
                   theta_count=0)


def _acquire(setup: EstimatorSetup, filt: smc.FilterState, rest: rest_tilt.RestWindow | None,
             t_s: float, x_hat: np.ndarray
             ) -> tuple[smc.FilterState, rest_tilt.RestWindow, bool]:
    """One frame of the acquisition: the swing's extremes grown by x_hat; at its end theta1,
    theta2 from them and the score restarted (module docstring). (filter, window, acquiring)"""
    yaw = setup.rigid  # the point mass's tilt does not turn with phi_z (rest_tilt)
    rest = (rest_tilt.RestWindow.start(t_s, x_hat, yaw) if rest is None
            else rest.add(t_s, x_hat, yaw))
    if rest.span_s < setup.config.acquisition_s:
        return filt, rest, True
    theta = setup.with_angles(filt.theta, rest.tilt())  # rest_tilt A1
    return replace(filt, theta=theta, alpha=np.zeros_like(filt.alpha), information=None), \
        rest, False


_AGREEMENT_PARTICLES = 128  # the subsample each camera's own best fit is sought in
_REPEAT_STRIDE = 61  # pixels compared to tell a repeated image: sensor noise differs in each
_REPEAT_HEAD = 64  # compared first: a fresh image almost always differs there already


def _same_image(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether b repeats a, judged on every 61st pixel (noise makes any fresh image differ)."""
    if a.shape != b.shape:
        return False
    a, b = a.reshape(-1)[::_REPEAT_STRIDE], b.reshape(-1)[::_REPEAT_STRIDE]
    # A fresh image differs within its first pixels compared: those first (comparing all
    # 12.9k strided pixels of a 1024 x 768 image took ~30 us, the first 64 ~5 us)
    head = slice(0, _REPEAT_HEAD)
    return np.array_equal(a[head], b[head]) and np.array_equal(a, b)


def _repeated(state: EstimatorState, images: tuple[np.ndarray | None, ...]) -> tuple[bool, ...]:
    """For each camera, whether its image repeats the camera's previous one (a frozen camera)."""
    previous = state.camera_images or (None,) * len(images)
    return tuple(image is not None and before is not None
                 and (before is image or _same_image(before, image))
                 for image, before in zip(images, previous, strict=True))


def camera_health(setup: EstimatorSetup, state: EstimatorState, frame: CameraFrame,
                  prepared: tuple[np.ndarray | None, ...], repeated: tuple[bool, ...],
                  x_hat: np.ndarray, particles: np.ndarray,
                  scored: tuple[np.ndarray, tuple, np.ndarray, np.ndarray] | None = None
                  ) -> tuple[tuple[float, ...], tuple[int, ...], tuple[float, ...]]:
    """Each camera's score of the estimate, its count of repeated images and its disagreement
    with the estimate (EstimatorState); `repeated` from `_repeated`, `prepared` the images
    fused (None for a repeated one). `scored`: `_Observe.scored`, used if it is of `particles`
    and `prepared`."""
    n = len(frame.images)
    repeats = state.camera_repeats or (0,) * n
    every = max(1, particles.shape[0] // _AGREEMENT_PARTICLES)
    observation = setup.observation
    if scored is not None and scored[0] is particles and scored[1] is prepared:
        own, seen = scored[2][:, ::every], scored[3][:, ::every]
    else:
        own, seen = observation.contrast_by_camera(particles[::every, :3], prepared)[2:]
    own_x, seen_x = observation.contrast_by_camera(x_hat[None, :3], prepared)[2:]
    temperature = observation.config.temperature
    scores, counts, disagreement = [], [], []
    for c, image in enumerate(frame.images):
        if image is None or repeated[c]:  # nothing fused from this camera: nothing to score
            scores.append(np.nan)
            counts.append(repeats[c] + 1 if repeated[c] else repeats[c])
            disagreement.append(np.nan)
            continue
        # Camera c's own score of x_hat, then of the subsample (its best fit among them)
        score, seen_c = np.r_[own_x[c], own[c]], np.r_[seen_x[c], seen[c]]
        scores.append(float(score[0]) if seen_c[0] > 0 else np.nan)
        disagreement.append(float(np.max(score) - score[0]) / temperature if seen_c[0] > 0
                            else np.nan)
        counts.append(0)
    return tuple(scores), tuple(counts), tuple(disagreement)


class ParticleFilterEstimator(LeafSystem):
    """Particle-filter estimator of the trolley state and centre of mass (module docstring).

    .. pydrake_system::

        name: ParticleFilterEstimator
        input_ports:
        - camera_frame
        output_ports:
        - x_hat
        - theta
        - t_hat
        - ess
        - spread
        - stats
        - camera_health

    ``camera_frame`` is the latest ``CameraFrame`` (or None), polled every ``poll_period_s``.
    ``x_hat`` (6) is the posterior mean (eq. 31), ``theta`` (4) = (theta1 rad, theta2 rad,
    theta3 m, theta4), theta4 the rigid body's load fraction or 1 for the point mass
    (drake_swing.estimation.dynamics), ``t_hat`` (1) the acquisition time of the frame used
    (NaN before the first), ``ess`` (1), ``spread`` (6) the posterior standard deviations,
    ``stats`` (3) = [frames processed, frames skipped, last step's wall-clock time in ms],
    ``camera_health`` (3 C for C cameras) = [each camera's score of x_hat (NaN: no image),
    each camera's repeated images, each camera's disagreement with x_hat in e-folds].
    """

    def __init__(self, setup: EstimatorSetup, poll_period_s: float, background: bool = False
                 ) -> None:
        super().__init__()
        self._setup = setup
        self._background = _BackgroundStep() if background else None
        self._cameras = len(setup.observation.cameras)
        # Compile (or load from numba's cache) every kernel now, not on the first live frame.
        setup.observation.warm_up()
        setup.dynamics.warm_up()
        score_kernels.warm_up()
        self._frame = self.DeclareAbstractInputPort("camera_frame", AbstractValue.Make(None))
        self._state = self.DeclareAbstractState(AbstractValue.Make(EstimatorState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(poll_period_s, 0.0, self._poll)
        ticket = {self.abstract_state_ticket(self._state)}
        for name, size, fn in (
                ("x_hat", 6, lambda s: s.x_hat),
                ("theta", PORT_SIZE, self._theta),
                ("t_hat", 1, lambda s: [s.t_frame]),
                ("ess", 1, lambda s: [s.ess]),
                ("spread", 6, lambda s: s.spread),
                ("stats", 3, lambda s: [s.processed, s.skipped, s.compute_ms]),
                ("camera_health", 3 * self._cameras, self._camera_health)):
            self.DeclareVectorOutputPort(name, size, self._out(fn), prerequisites_of_calc=ticket)

    def _camera_health(self, s: EstimatorState) -> np.ndarray:
        if not s.camera_score:
            nan = np.full(self._cameras, np.nan)
            return np.r_[nan, np.zeros(self._cameras), nan]
        return np.concatenate((s.camera_score, s.camera_repeats, s.camera_disagreement))

    def _theta(self, s: EstimatorState) -> np.ndarray:
        theta = self._setup.theta_initial if s.filter is None else s.filter.theta
        return self._setup.dynamics.port_theta(theta)

    def _out(self, fn):
        def calc(context: Context, output: BasicVector) -> None:
            output.SetFromVector(fn(context.get_abstract_state(self._state).get_value()))
        return calc

    def estimator_state(self, context: Context) -> EstimatorState:
        return context.get_abstract_state(self._state).get_value()

    def step(self, state: EstimatorState, frame: CameraFrame) -> EstimatorState:
        """One filter step from `state` on `frame`, in the calling thread (what a poll does)."""
        return estimator_step(self._setup, state, frame)

    def close(self) -> None:
        """Ends the background step's worker thread (waits for a step under way)."""
        if self._background is not None:
            self._background.close()

    def _poll(self, context: Context, state: State) -> EventStatus:
        # Most of the ~500 polls a second see no new frame: the port and state at first hand.
        frame = self._frame.Eval(context)
        current = before = context.get_abstract_state(self._state).get_value()
        if self._background is not None:
            current = self._background.result(context, current) or current
        if frame is not None and frame.seq != current.last_seq:
            if self._background is None:
                current = estimator_step(self._setup, current, frame)
            else:
                self._background.start(context, self._setup, current, frame)
        return write_if_changed(state, self._state, before, current)  # most polls: unchanged


BACKGROUND_PRIORITY_BELOW = 5  # the worker's real-time priority under its poll thread's


def _below(priority: int) -> None:
    """The worker thread runs at SCHED_FIFO `BACKGROUND_PRIORITY_BELOW` under the real-time
    control thread that polls it (module docstring), so that the 125 Hz cycle and the driver
    come first; under a thread at normal scheduling it stays at what it inherited."""
    if priority > 0:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(
                max(priority - BACKGROUND_PRIORITY_BELOW, 1)))
        except OSError:
            pass  # not permitted: the worker keeps what it inherited


class _BackgroundStep:
    """At most one `estimator_step` in a worker thread (module docstring): a resource held on
    the system, like a camera's grab thread; what it computes enters the Context at a poll."""

    def __init__(self) -> None:
        self._executor: ThreadPoolExecutor | None = None
        # (the Context and its state the step started from, the step): a result is only that
        # Context's (the states of fresh Contexts are one shared value, so not the state alone)
        self._job: tuple[Context, EstimatorState, Future] | None = None

    def start(self, context: Context, setup: EstimatorSetup, current: EstimatorState,
              frame: CameraFrame) -> None:
        if self._job is not None:
            return  # busy: the newest frame is taken when this step is done
        if self._executor is None:
            # (SCHED_FIFO and SCHED_RR threads have a priority >= 1, the others 0.)
            self._executor = ThreadPoolExecutor(1, thread_name_prefix="estimator",
                                                initializer=_below,
                                                initargs=(os.sched_getparam(0).sched_priority,))
        threads = numba.get_num_threads()  # per thread in numba: the poll's, for the worker

        def step() -> EstimatorState:
            numba.set_num_threads(threads)
            return estimator_step(setup, current, frame)

        self._job = (context, current, self._executor.submit(step))

    def result(self, context: Context, current: EstimatorState) -> EstimatorState | None:
        """The finished step started from `context` at `current`, else None (not done, none,
        or another Context's, which is dropped); a step's exception is raised here."""
        if self._job is None or not self._job[2].done():
            return None
        started_in, start, future = self._job
        self._job = None
        finished = future.result()
        return finished if started_in is context and start is current else None

    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
        self._job = None
