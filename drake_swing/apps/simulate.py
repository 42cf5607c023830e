"""`drake-swing simulate`: the paper's part-loading experiment (section 5.3) in simulation.

Each experiment runs the Figure 6 program in the closed loop of drake_swing.stations.loading_station
around the simulated world: step 1 estimates theta until `estimator.cutoff_s` (theta3, theta4
on for `estimator.dynamics_learning_s`), step 2 starts tracking at `program.start_s`, step 3
approaches T1, step 4 loads the cylinder onto the hook and unloads it (eq. 36). The run is
logged at the robot rate and scored against ground truth.

Ground truth for a rigid trolley (drake_swing.math.trolley): theta1, theta2 are minus its
equilibrium joint angles (at rest phi = -theta, eq. 11); for the point mass theta3 is its
equivalent pendulum length L_eq = I_a / (m d) about the axis it swings about (the larger
initial deviation from rest; at rest, where theta3 is not identifiable, about y), for the
rigid body (estimator.model) theta3 is |p_BCm| and theta4 the load's share of the mass.

Metrics (metrics.json, per experiment): see `Metrics`. The tool point E (frame
`cylinder_mouth`) is compared with its reference in the *true* trolley frame, p_BE =
X_WB_true^-1 p_WE against the program's X_BE(t), so every error of the chain (estimate,
prediction, filter, IK, servo) counts. A run ends at the program's end, or END_AFTER_S after
an aborted program has brought the robot home (or the simulated controller stopped it).
"""

import argparse
import json
import os
import shutil
import signal
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams, SceneGraphInspector
from pydrake.multibody.plant import ContactResults
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, EventStatus
from tqdm import tqdm

from drake_swing.math.trolley import TROLLEY_BODY
from drake_swing.resources import scenario_file
from drake_swing.scenario import Scenario, ScenarioError, load_scenario
from drake_swing.stations.loading_station import LoadingStation, simulated_station
from drake_swing.stations.simulated_world import World
from drake_swing.stations.ur5 import TOOL_FRAME
from drake_swing.systems.estimate_monitor import HEALTH_TRACKING_MM, describe
from drake_swing.systems.estimator import with_model_defaults
from drake_swing.systems.trajectory_source import (
    ABORTED,
    RETREAT,
    ProgramState,
)

EXPERIMENTS = {"stationary": scenario_file("stationary.yaml"),
               "moving": scenario_file("moving.yaml")}
SETTLE_TOLERANCE = (np.radians(0.1), np.radians(0.1), 0.02)  # rad, rad, relative
LOADING_TOLERANCE_MM = 6.0  # paper 5.3: 22 mm bore over the hook
END_AFTER_S = 0.5  # the run ends this long after an abort reached home or a protective stop
PROGRAM_TAIL_S = 1.0  # and this long after the program's unload
# Contact first (it is never acceptable), then an abort (the program or a protective stop ended
# the run early), then whether the load made it within the tolerance.
OUTCOMES = ("loaded", "aborted", "contact", "missed")


@dataclass
class Metrics:
    theta_true: list[float]  # theta1 rad, theta2 rad, theta3 m
    theta_hat: list[float]  # at the end (theta3, theta4 learn after the cut-off)
    theta_settle_s: list[float | None]  # last entry into tolerance before the cut-off
    angle_rmse_deg: list[float]  # estimate vs truth at the camera rate, after the cut-off
    prediction_rmse_deg: list[float]  # predictor vs truth at 125 Hz, after the cut-off
    hold_rmse_deg: list[float]  # zero-order hold of the latest estimate, same samples
    ee_error_mm: dict  # rms, max of |p_BE - p_BE_desired| during step 4
    min_clearance_mm: float  # signed distance cylinder <-> trolley during step 4
    retreat_clearance_mm: float | None  # the same while retreating (None: no retreat)
    # The longest wait of any retreat in front of the trolley for the way home (None: no
    # retreat); safety.home_wait_s or more: it went home with the way still shut.
    home_wait_s: float | None
    # How many of the run's retreats went home round the trolley (the rest by the blend).
    round_homes: int
    # The tool's largest distance from the program's reference before the first abort (the
    # whole run without one), from the monitor's tracking check (safety.max_tracking_error_mm).
    max_tracking_error_mm: float | None
    # Of the go window (program.start_s + safety.go_timeout_s), how long the approach check
    # passed on the TRUE trolley pose: 0 means the hook faced away the whole time, so no
    # estimate could have started the approach (the free yaw of a rigid trolley).
    approach_open_s: float
    contact: bool  # any contact between robot and trolley during the run
    # Each contact, checked after every plant step: start_s, end_s (its first and last step in
    # contact), depth_mm (deepest), robot, trolley (the geometries there); the first
    # _ContactLog.MAX_EVENTS of contact_count.
    contact_events: list[dict]
    contact_count: int
    loading_ok: bool  # the whole program ran, within the tolerance, without contact
    outcome: str  # loaded | aborted | contact | missed (OUTCOMES)
    abort_reason: str  # why the program, the controller or the joint limiter stopped ("": none)
    abort_time_s: float | None
    retries: int  # how often the program started again after a retreat (safety.max_retries)
    retried_aborts: list[dict]  # each abort that was retried: time_s, reason
    joint_limited_periods: int  # robot periods in which the joint limiter shaped the IK's command
    solver_failure: str  # the simulation ended early with the robot at rest ("": it did not)
    frames: dict  # captured, processed, dropped (images)
    estimator_ms: dict  # median, p99 of the wall-clock time per filter step
    realtime_factor: float  # simulated / wall-clock seconds
    sim_time_s: float
    wall_time_s: float


def theta_true(world: World, scenario: Scenario) -> np.ndarray:
    """The true parameters of the estimator's model (module docstring; rigid body: theta3 is
    the pivot-to-centre-of-mass distance |p_BCm|, theta4 the load's share of the mass)."""
    mp = world.mass_properties
    phi_eq = mp.equilibrium_angles()
    if with_model_defaults(scenario.estimator).model == "rigid_body":
        load = scenario.trolley.load
        return np.array([-phi_eq[0], -phi_eq[1], float(np.linalg.norm(mp.p_BCm)),
                         (load.mass_kg if load else 0.0) / mp.mass])
    deviation = np.abs(np.radians(scenario.trolley.initial_angles_deg[:2]) - phi_eq)
    axis = 0 if deviation[0] > deviation[1] else 1
    return np.array([-phi_eq[0], -phi_eq[1], mp.equivalent_length()[axis]])


def settle_time(t: np.ndarray, estimate: np.ndarray, truth: float, tolerance: float
                ) -> float | None:
    """First time after which |estimate - truth| stays within tolerance (None if it never does)."""
    outside = np.flatnonzero(np.abs(estimate - truth) > tolerance)
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == len(t) - 1:
        return None
    return float(t[outside[-1] + 1])


class _Contacts:
    """Geometry sets of the robot's carried cylinder and of the trolley, for distance queries."""

    def __init__(self, world: World) -> None:
        plant = world.plant
        self.cylinder = set(plant.GetCollisionGeometriesForBody(plant.GetBodyByName("cylinder")))
        self.trolley = {g for b in plant.GetBodyIndices(world.trolley)
                        for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))}
        self.robot = {g for b in plant.GetBodyIndices(world.robot)
                      for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))}
        # The cylinder-trolley pairs in either order: one lookup a pair of the query.
        self._pairs = {p for a in self.cylinder for b in self.trolley for p in ((a, b), (b, a))}

    def clearance(self, query) -> float:
        """Smallest signed distance between cylinder and trolley (m), +inf beyond 0.1 m."""
        best = np.inf
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.1):
            if (pair.id_A, pair.id_B) in self._pairs:
                best = min(best, pair.distance)
        return best

    def deepest_penetration(self, contact_results: ContactResults,
                            inspector: Callable[[], SceneGraphInspector]
                            ) -> tuple[float, str, str] | None:
        """The deepest robot-trolley penetration in the plant's contact results, (depth m,
        robot geometry, trolley geometry) by frame and geometry name; None if there is none.
        The plant's output ports are sampled: its results are the point pairs of the
        configuration its last step started from, kept in its state, so the check costs no
        geometry query of its own (issue 14). `inspector()` names the geometries."""
        deepest = None
        for i in range(contact_results.num_point_pair_contacts()):
            pair = contact_results.point_pair_contact_info(i).point_pair()
            a, b = (pair.id_A, pair.id_B) if pair.id_A in self.robot else (pair.id_B, pair.id_A)
            if a in self.robot and b in self.trolley and (deepest is None
                                                          or pair.depth > deepest[0]):
                deepest = (pair.depth, a, b)
        if deepest is None:
            return None
        inspector = inspector()

        def name(g) -> str:  # e.g. ur5::upper_arm_link/Cylinder_1
            frame, geometry = inspector.GetName(inspector.GetFrameId(g)), inspector.GetName(g)
            return f"{frame}/{geometry.split('::')[-1]}"

        return deepest[0], name(deepest[1]), name(deepest[2])


class _ContactLog:
    """Robot-trolley contact as events: each run of consecutive plant steps in contact, with
    its first and last step's time, its deepest penetration and the geometries there."""

    MAX_EVENTS = 20  # the first ones are kept; `count` counts them all

    def __init__(self) -> None:
        self.events: list[dict] = []
        self.count = 0
        self._current: dict | None = None  # the event of the steps in contact now

    @property
    def in_contact(self) -> bool:
        """Whether the last step added was in contact (an event is open)."""
        return self._current is not None

    def add(self, t: float, deepest: tuple[float, str, str] | None) -> None:
        """The deepest penetration in the configuration at t (None: no contact)."""
        if deepest is None:
            self._current = None
            return
        depth_mm, robot, trolley = deepest[0] * 1e3, deepest[1], deepest[2]
        if self._current is None:
            self.count += 1
            self._current = {"start_s": t, "end_s": t, "depth_mm": depth_mm,
                             "robot": robot, "trolley": trolley}
            if len(self.events) < self.MAX_EVENTS:
                self.events.append(self._current)
            return
        self._current["end_s"] = t
        if depth_mm > self._current["depth_mm"]:
            self._current.update(depth_mm=depth_mm, robot=robot, trolley=trolley)


def run_experiment(name: str, scenario: Scenario, output: Path | None, progress: bool = True,
                   record_meshcat: bool = True) -> tuple[Metrics, dict]:
    meshcat = Meshcat(MeshcatParams(host="localhost")) if record_meshcat else None
    world, station, simulator = simulated_station(scenario, meshcat)
    duration = _longest_run(scenario, station)
    recorder = LoadingRecorder(world, station, scenario.robot.servo.period_s)
    with tqdm(total=recorder.samples(duration), disable=not progress, unit="step", desc=name,
              position=list(EXPERIMENTS).index(name) if name in EXPERIMENTS else 0,
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                         "[{elapsed}<{remaining}]") as bar:
        recorder.on_sample = lambda: bar.update(1)
        simulator.set_monitor(recorder.monitor)
        simulator.Initialize()
        if meshcat is not None:
            meshcat.StartRecording(frames_per_second=30.0,
                                   set_visualizations_while_recording=False)
        start = time.perf_counter()
        ended, solver_failure = _advance(simulator, world, station, duration)
        wall = time.perf_counter() - start
    log = recorder.log(simulator.get_context(), wall, ended)
    log["solver_failure"] = np.array(solver_failure)
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    metrics = _score(world, scenario, station, log)
    if output is not None:
        output.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(output / f"{name}_log.npz", **log)
        from drake_swing.apps.plots import plot_experiment

        plot_experiment(name, log, asdict(metrics), scenario, output)
        if meshcat is not None:
            (output / f"{name}_meshcat.html").write_text(meshcat.StaticHtml())
    return metrics, log


def _longest_run(scenario: Scenario, station: LoadingStation) -> float:
    """An upper bound of the run (the recorder ends it when the program has ended): the latest
    go, the program, and per retry a retreat, the wait for health and the program again."""
    p, safety = station.program, scenario.safety
    t_end = p.program.t_end
    if not safety.enabled:
        return p.start_s + t_end + PROGRAM_TAIL_S
    # A retreat takes at most the program's own time (speed factors >= 1 are not required,
    # so scale it), the wait for the way home and the blend home, or the way home
    # round the trolley (within the UR5's reach, 0.85 m, of a base 0.65 m from the pivot: a
    # path of at most pi 1.5 m + 3 m); then the wait at home, then the program again.
    round_home_s = (np.pi * 1.5 + 3.0) / safety.home_speed_m_s
    slowest = min(1.0, safety.retreat_speed_factor, safety.exit_speed_factor)
    retreat = (t_end / slowest + safety.home_wait_s
               + max(p.blend_s, round_home_s))
    per_retry = retreat + safety.go_timeout_s + safety.retry_healthy_s + t_end
    return (p.start_s + safety.go_timeout_s + t_end + PROGRAM_TAIL_S
            + safety.max_retries * per_retry + retreat)


def _advance(simulator: Simulator, world: World, station: LoadingStation, duration: float
             ) -> tuple[float, str]:
    """Runs to `duration` or to the recorder's end of the run; returns where the run ended and
    why early ("": it did not).

    Drake's SAP contact solver has been seen to diverge with the arm at rest: after a
    protective stop, and at home after a retreat, waiting for a retry (the trolley, struck
    earlier or swinging wide, turning against the limit of its yaw joint, or with nothing
    found). The outcome is then decided (`aborted`), so that failure ends the run where it
    happened instead of losing it, and the metrics say so (`solver_failure`). Any other
    failure is raised.
    """
    try:
        simulator.AdvanceTo(duration)
    except RuntimeError as e:
        root = simulator.get_context()
        stopped = np.isfinite(_stop_time(world, station, root))
        at_home = station.trajectory.program_state(
            station.trajectory.GetMyContextFromRoot(root)).mode == ABORTED
        if not (stopped or at_home):
            raise
        t = float(root.get_time())
        return t, f"{' '.join(str(e).split())[:80]} (at {t:.3f} s, robot at rest)"
    return float(simulator.get_context().get_time()), ""


class LoadingRecorder:
    """The experiment's log at the robot rate: a Simulator monitor, sampled every `period_s`.

    At each sample time t (k * period_s) it reads, from the root Context after the step to t
    (what a publish event at t would see): the true trolley angles, the predictor's state, the
    latest estimate, the bore mouth in the true trolley frame and its reference, the
    cylinder-trolley clearance during step 4, the program's mode and the measured joints; and
    every new estimate at the camera rate. Any
    robot-trolley contact it checks after every plant step. `log()` returns the arrays `_score`
    and the plots use.
    """

    def __init__(self, world: World, station: LoadingStation, period_s: float) -> None:
        self._world, self._station, self._period = world, station, period_s
        self._tool = world.plant.GetFrameByName(TOOL_FRAME)
        self._contacts = _Contacts(world)
        # The ports it reads, looked up once: the monitor runs after every plant step and
        # samples at the robot rate, 5000 times a run (issue 14). The truth from the plant
        # itself: the world's X_WB port would convert the poses of all bodies first.
        plant, s = world.plant, station
        self._query = station.world.GetOutputPort("query_object")
        self._trolley_state = plant.get_state_output_port(world.trolley)
        self._trolley_body = plant.GetBodyByName(TROLLEY_BODY, world.trolley)
        self._contact_results = plant.get_contact_results_output_port()
        self._plant_step = plant.time_step()
        self._x_now = s.predictor.GetOutputPort("x_now")
        self._health = s.monitor.GetOutputPort("health")
        # The subsystems whose Contexts a sample reads (`_subcontexts`).
        self._systems = {"world": s.world, "estimator": s.estimator, "predictor": s.predictor,
                         "trajectory": s.trajectory, "monitor": s.monitor}
        self._rows: list[np.ndarray] = []
        self._robot_rows: list[np.ndarray] = []  # program mode, measured joints
        self._frames: list[np.ndarray] = []
        self._clearance: list[float] = []
        self._retreat_clearance: list[float] = []
        self._open_samples = 0  # samples of the go window with the true hook approachable
        self._contact_log = _ContactLog()
        self._last_seq = -1
        self._next = period_s
        self._due = self._next - 1e-9  # the next sample is taken at or after this time
        self.on_sample = lambda: None

    def samples(self, duration_s: float) -> int:
        return len(np.arange(self._period, duration_s + 1e-9, self._period))

    def monitor(self, root_context: Context) -> EventStatus:
        t = root_context.get_time()
        # Contact at every plant step, not only at the samples: an impact lasts a few steps
        # (envelope trial 22 of seed 0: the trolley's yaw rate went from -5 to +48 deg/s
        # between two samples that both saw no contact). The plant's (sampled) contact results
        # after the step to t are those of the configuration it stepped from, at t - dt.
        plant_context = self._world.plant.GetMyContextFromRoot(root_context)
        results = self._contact_results.Eval(plant_context)
        # Nearly every step has no point pair at all: then there is nothing to look for, and
        # nothing to end unless an event is open.
        if results.num_point_pair_contacts() or self._contact_log.in_contact:
            self._contact_log.add(t - self._plant_step, self._contacts.deepest_penetration(
                results, lambda: self._query.Eval(
                    self._station.world.GetMyContextFromRoot(root_context)).inspector()))
        if t < self._due:
            return EventStatus.DidNothing()
        self._next += self._period
        self._due = self._next - 1e-9
        contexts = self._subcontexts(root_context)
        contexts["plant"] = plant_context
        self._sample(t, contexts)
        self.on_sample()
        return self._end_of_run(t, root_context, contexts["trajectory"])

    def _subcontexts(self, root_context: Context) -> dict[str, Context]:
        """The Contexts of `_systems` in `root_context`, each looked up once a sample."""
        return {name: system.GetMyContextFromRoot(root_context)
                for name, system in self._systems.items()}

    def _end_of_run(self, t: float, root_context: Context, tc: Context) -> EventStatus:
        """Ends the run PROGRAM_TAIL_S after the program's end, END_AFTER_S after it aborted
        for good (home reached, no retry left) or after a protective stop.

        Nothing is left to decide then, and simulating the idle cell on would only cost time
        (and has made Drake's SAP solver diverge with the arm at rest, once several seconds
        after an abort).
        """
        trajectory = self._station.trajectory
        t_stop = _stop_time(self._world, self._station, root_context)
        end = trajectory.finished(tc)
        aborted = trajectory.program_state(tc).mode == ABORTED
        ends = [t_stop + END_AFTER_S, end + (END_AFTER_S if aborted else PROGRAM_TAIL_S)]
        if any(t >= e - 1e-9 for e in ends if np.isfinite(e)):
            return EventStatus.ReachedTermination(trajectory, "the program ended")
        return EventStatus.DidNothing()

    def _sample(self, t: float, contexts: dict[str, Context]) -> None:
        station, program, plant_context = self._station, self._station.program, contexts["plant"]
        truth = self._trolley_state.Eval(plant_context)
        X_WB = self._world.plant.EvalBodyPoseInWorld(plant_context, self._trolley_body)
        p_WE = self._tool.CalcPoseInWorld(plant_context).translation()
        est = station.estimator.estimator_state(contexts["estimator"])
        x_pred = self._x_now.Eval(contexts["predictor"])
        tc = contexts["trajectory"]
        X_WE_des = station.trajectory.reference_X_WE(tc, t, lambda: X_WB)
        X_BW = X_WB.inverse()
        in4 = station.trajectory.in_step4(tc, t)
        health = self._health.Eval(contexts["monitor"])
        state = station.trajectory.program_state(tc)
        retreating = state.mode == RETREAT
        if in4 or retreating:
            distance = self._contacts.clearance(self._query.Eval(contexts["world"]))
            (self._clearance if in4 else self._retreat_clearance).append(distance)
        if self._in_go_window(t):
            X_BE_home = X_BW @ program.X_WE_home
            self._open_samples += station.trajectory.approach_open(X_BE_home)
        self._robot_rows.append(np.append(state.mode, self._world.plant.GetPositions(
            plant_context, self._world.robot)))
        row = np.empty(18 + len(health))
        row[0] = t
        row[1:4], row[4:7], row[7:10] = truth[:3], x_pred[:3], est.x_hat[:3]
        row[10:13], row[13:16] = X_BW @ p_WE, (X_BW @ X_WE_des).translation()
        row[16], row[17:-1], row[-1] = float(in4), health, state.retries
        self._rows.append(row)
        if est.last_seq != self._last_seq and est.filter is not None:
            self._last_seq = est.last_seq
            # theta last: its size is the model's (3 point mass, 4 rigid body).
            self._frames.append(np.concatenate(([est.t_frame], est.x_hat[:3], [est.compute_ms],
                                                est.filter.theta)))

    def _in_go_window(self, t: float) -> bool:
        p = self._station.program
        return p.start_s - 1e-9 <= t <= p.start_s + p.go_timeout_s + 1e-9

    def log(self, root_context: Context, wall_time_s: float, sim_time_s: float) -> dict:
        rows, frames = np.array(self._rows), np.array(self._frames)
        robot_rows = np.array(self._robot_rows)
        wc = self._station.world.GetMyContextFromRoot(root_context)
        stats = self._station.world.GetOutputPort("camera_stats").Eval(wc)
        est = self._station.estimator.estimator_state(
            self._station.estimator.GetMyContextFromRoot(root_context))
        program_state = self._station.trajectory.program_state(
            self._station.trajectory.GetMyContextFromRoot(root_context))
        return {
            "t": rows[:, 0], "phi_true": rows[:, 1:4], "phi_pred": rows[:, 4:7],
            "phi_hold": rows[:, 7:10], "p_BE": rows[:, 10:13], "p_BE_desired": rows[:, 13:16],
            "step4": rows[:, 16].astype(bool), "health": rows[:, 17:-1], "attempt": rows[:, -1],
            "program_mode": robot_rows[:, 0], "q": robot_rows[:, 1:],
            "t_frame": frames[:, 0],
            "phi_hat": frames[:, 1:4], "theta_hat": frames[:, 5:],
            "estimator_ms": frames[:, 4], "clearance": np.array(self._clearance),
            "retreat_clearance": np.array(self._retreat_clearance),
            "contact": np.array(self._contact_log.count > 0),
            "contact_events": np.array([[e["start_s"], e["end_s"], e["depth_mm"]]
                                        for e in self._contact_log.events]).reshape(-1, 3),
            "contact_geometries": np.array([[e["robot"], e["trolley"]]
                                            for e in self._contact_log.events],
                                           dtype=str).reshape(-1, 2),
            "contact_count": np.array(self._contact_log.count),
            "approach_open_s": np.array(self._open_samples * self._period),
            "frames": np.array([stats[0], est.processed, stats[2]]),
            "wall_time_s": np.array(wall_time_s), "sim_time_s": np.array(sim_time_s),
            "abort_time_s": np.array(self._abort_time(program_state, root_context)),
            "home_wait_s": np.array(self._station.trajectory.home_wait_s(program_state)),
            "round_homes": np.array(program_state.round_homes),
            "abort_reason": np.array(self._abort_reason(program_state, root_context)),
            "joint_limited": np.array(self._station.limiter.GetOutputPort("limited").Eval(
                self._station.limiter.GetMyContextFromRoot(root_context))[0]),
            "retried_abort_times": np.array([t for t, _ in program_state.earlier_aborts]),
            "retried_abort_reasons": np.array(
                [f"abort and retreat: {_abort_text(h)}" for _, h in program_state.earlier_aborts],
                dtype=str),
        }

    def _abort_time(self, s: ProgramState, root_context: Context) -> float:
        stopped = _stop_time(self._world, self._station, root_context)
        return stopped if np.isfinite(stopped) else s.t_abort

    def _abort_reason(self, s: ProgramState, root_context: Context) -> str:
        """Why the run ended early ("" if it did not): the servo's stop, the joint limiter's, or
        the program's abort."""
        servo = self._world.servo
        stop = servo.stop_reason(servo.GetMyContextFromRoot(root_context))
        if stop is not None:
            return stop
        limiter = self._station.limiter
        t_stop = limiter.GetOutputPort("stopped").Eval(
            limiter.GetMyContextFromRoot(root_context))[0]
        if np.isfinite(t_stop):
            return (f"joint limiter stop at t = {t_stop:.3f} s: the IK's command was beyond the "
                    "robot's limits for control.joint_limiter.max_shaped_s")
        if not s.aborted:
            return ""
        why = _abort_text(s.health_at_abort)
        if np.isnan(s.t0):  # aborted before tracking started
            if s.blocked:
                return f"no go within safety.go_timeout_s: {s.blocked}"
            return f"no go: no healthy estimate within safety.go_timeout_s ({why})"
        return f"abort and retreat: {why}"


def _stop_time(world: World, station: LoadingStation, root_context: Context) -> float:
    """When the robot was stopped, by its controller or by the joint limiter (NaN: not)."""
    times = [system.GetOutputPort("stopped").Eval(system.GetMyContextFromRoot(root_context))[0]
             for system in (world.servo, station.limiter)]
    finite = [t for t in times if np.isfinite(t)]
    return min(finite) if finite else float("nan")


def _abort_text(health: tuple[float, ...]) -> str:
    return describe(np.array(health)) if health else "unknown"


def _max_tracking_error_mm(log: dict) -> float | None:
    aborts = np.r_[float(log["abort_time_s"]), log["retried_abort_times"]]
    first_abort = np.nanmin(aborts) if np.isfinite(aborts).any() else np.inf
    error = log["health"][log["t"] < first_abort, HEALTH_TRACKING_MM]
    return round(float(np.nanmax(error)), 3) if np.isfinite(error).any() else None


def _contact_events(log: dict) -> list[dict]:
    return [{"start_s": round(float(start), 3), "end_s": round(float(end), 3),
             "depth_mm": round(float(depth), 3), "robot": str(robot), "trolley": str(trolley)}
            for (start, end, depth), (robot, trolley)
            in zip(log["contact_events"], log["contact_geometries"], strict=True)]


def _rmse_deg(error: np.ndarray) -> list[float]:
    return np.degrees(np.sqrt(np.mean(error**2, axis=0))).round(5).tolist()


def _score(world: World, scenario: Scenario, station: LoadingStation, log: dict) -> Metrics:
    truth = theta_true(world, scenario)
    cutoff = scenario.estimator.cutoff_s
    t_frame, theta = log["t_frame"], log["theta_hat"]
    before = t_frame <= cutoff
    # theta at the end of the run: theta1, theta2 as the cut-off froze them (the mean of their
    # last iterates), theta3, theta4 as dynamics_learning_s left them (the estimator's module
    # docstring); without a frame after the cut-off, the last iterate.
    theta_hat = theta[-1]
    tolerance = np.array(SETTLE_TOLERANCE) * np.array([1.0, 1.0, truth[2]])
    settle = [settle_time(t_frame[before], theta[before, i], truth[i], tolerance[i])
              if before.any() else None for i in range(3)]
    # Truth at the frames' acquisition times (the 125 Hz log is dense enough to interpolate).
    phi_true_at_frames = np.stack([np.interp(t_frame, log["t"], log["phi_true"][:, i])
                                   for i in range(3)], 1)
    after_frames = t_frame > cutoff
    after = log["t"] > cutoff
    # The tool error of the last attempt: an earlier one was aborted and retreated.
    step4 = log["step4"] & (log["attempt"] == log["attempt"][-1])
    ee = np.linalg.norm(log["p_BE"][step4] - log["p_BE_desired"][step4], axis=1) * 1e3
    ee_rms = float(np.sqrt(np.mean(ee**2))) if ee.size else float("nan")
    ee_max = float(ee.max()) if ee.size else float("nan")
    contact = bool(log["contact"])
    abort_reason = str(log["abort_reason"])
    aborted = bool(abort_reason)
    loading_ok = bool(ee.size and ee_max < LOADING_TOLERANCE_MM and not contact and not aborted)
    outcome = ("contact" if contact else "aborted" if aborted else
               "loaded" if loading_ok else "missed")
    abort_time = float(log["abort_time_s"])
    clearance = log["clearance"]
    ms = log["estimator_ms"][1:]  # the first step is the search
    wall, sim = float(log["wall_time_s"]), float(log["sim_time_s"])
    frames = log["frames"].astype(int).tolist()
    return Metrics(
        theta_true=truth.round(6).tolist(), theta_hat=np.round(theta_hat, 6).tolist(),
        theta_settle_s=[None if s is None else round(s, 3) for s in settle],
        angle_rmse_deg=_rmse_deg(log["phi_hat"][after_frames] - phi_true_at_frames[after_frames]),
        prediction_rmse_deg=_rmse_deg(log["phi_pred"][after] - log["phi_true"][after]),
        hold_rmse_deg=_rmse_deg(log["phi_hold"][after] - log["phi_true"][after]),
        ee_error_mm={"rms": round(ee_rms, 3), "max": round(ee_max, 3)},
        min_clearance_mm=round(float(clearance.min()) * 1e3, 3) if clearance.size else None,
        retreat_clearance_mm=(round(float(log["retreat_clearance"].min()) * 1e3, 3)
                              if log["retreat_clearance"].size else None),
        max_tracking_error_mm=_max_tracking_error_mm(log),
        home_wait_s=(None if np.isnan(log["home_wait_s"])
                     else round(float(log["home_wait_s"]), 3)),
        round_homes=int(log["round_homes"]),
        approach_open_s=round(float(log["approach_open_s"]), 3),
        contact=contact, contact_events=_contact_events(log),
        contact_count=int(log["contact_count"]), loading_ok=loading_ok, outcome=outcome,
        abort_reason=abort_reason,
        abort_time_s=None if np.isnan(abort_time) else round(abort_time, 3),
        retries=int(log["attempt"][-1]), joint_limited_periods=int(log["joint_limited"]),
        solver_failure=str(log["solver_failure"]),
        retried_aborts=[{"time_s": round(float(t), 3), "reason": str(r)} for t, r in
                        zip(log["retried_abort_times"], log["retried_abort_reasons"],
                            strict=True)],
        frames={"captured": frames[0], "processed": frames[1], "dropped": frames[2]},
        estimator_ms={"median": round(float(np.median(ms)), 3),
                      "p99": round(float(np.percentile(ms, 99)), 3)},
        realtime_factor=round(sim / wall, 4), sim_time_s=sim, wall_time_s=round(wall, 2),
    )


def _run_one(name: str, scenario_file: Path | None, scenario_text: str | None, output: Path,
             progress: bool, record_meshcat: bool, threads: int = 0) -> dict:
    if threads:
        # One process per core: numba's own threads would only oversubscribe the cores.
        import numba

        numba.set_num_threads(threads)
    # The user's overlays apply on top of the experiment's built-in scenario.
    files = [EXPERIMENTS[name]] + ([scenario_file] if scenario_file is not None else [])
    metrics, _ = run_experiment(name, load_scenario(files, scenario_text), output, progress,
                                record_meshcat)
    return asdict(metrics)


def run_experiments(experiments: list[str], scenario_file: Path | None, scenario_text: str | None,
        output: Path, progress: bool = True, record_meshcat: bool = True, jobs: int = 1
        ) -> dict:
    """Runs the named experiments (in `jobs` processes); writes output/metrics.json.

    The experiments are independent simulations, so on a 2-core machine two run side by side
    in about the time of one. Each process has its own numba and VTK state.

    Everything is written into a hidden temporary directory inside `output` and moved into
    place only when every experiment has finished, metrics.json last: a failed or interrupted
    run (Ctrl-C, SIGTERM) stops the workers, removes its temporary directory and leaves the
    earlier results in `output` as they were.
    """
    output = Path(output)
    output.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=".simulate-partial-", dir=output))
    try:
        document = _run_into(experiments, scenario_file, scenario_text, staging, progress,
                             record_meshcat, jobs)
        (staging / "metrics.json").write_text(json.dumps(document, indent=2))
        _move_into_place(staging, output)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return document


def _run_into(experiments: list[str], scenario_file: Path | None, scenario_text: str | None,
              output: Path, progress: bool, record_meshcat: bool, jobs: int) -> dict:
    parallel = jobs > 1 and len(experiments) > 1
    args = [(name, scenario_file, scenario_text, output, progress, record_meshcat,
             1 if parallel else 0) for name in experiments]
    if not parallel:
        return {"experiments": {name: _run_one(*a)
                                for name, a in zip(experiments, args, strict=True)}}
    import multiprocessing
    from multiprocessing.connection import wait

    # One spawned process per experiment, at most `jobs` at a time, each answering on its own
    # pipe (no pool: its semaphores would be reported leaked after a terminate). On any
    # exception (Ctrl-C, SIGTERM, a failed experiment) the others are terminated, so that none
    # goes on writing after the run has been abandoned.
    context = multiprocessing.get_context("spawn")
    pending = list(zip(experiments, args, strict=True))
    running: dict = {}  # parent end of the pipe -> (name, process)
    results: dict[str, dict] = {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                name, a = pending.pop(0)
                parent, child = context.Pipe(duplex=False)
                process = context.Process(target=_worker, args=(child, a), name=name)
                # Started with SIGINT ignored (inherited through exec), so that a Ctrl-C
                # while it imports cannot kill it with a traceback: the parent handles it.
                previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
                try:
                    process.start()
                finally:
                    signal.signal(signal.SIGINT, previous)
                child.close()
                running[parent] = (name, process)
            for conn in wait(list(running)):
                name, process = running.pop(conn)
                try:
                    ok, value = conn.recv()
                except EOFError:
                    process.join()
                    ok, value = False, RuntimeError(f"experiment {name}: its process died "
                                                    f"(exit code {process.exitcode})")
                conn.close()
                process.join()
                if not ok:
                    raise value
                results[name] = value
    finally:
        for conn, (_, process) in running.items():
            process.terminate()
            process.join()
            conn.close()
    return {"experiments": {name: results[name] for name in experiments}}


def _worker(conn, args: tuple) -> None:
    """One experiment in a spawned process; SIGINT is the parent's to handle."""
    import threading

    # tqdm's default lock is a multiprocessing semaphore: a worker terminated with it would
    # leave the resource tracker warning about it on the user's terminal. A thread lock does
    # the same job within this process (bars of other processes were never coordinated).
    tqdm.set_lock(threading.RLock())
    try:
        reply = (True, _run_one(*args))
    except Exception as e:  # sent to the parent, which raises it
        reply = (False, e)
    try:
        conn.send(reply)
    except Exception:  # an exception that does not pickle
        conn.send((False, RuntimeError(f"{type(reply[1]).__name__}: {reply[1]}")))
    conn.close()


def _move_into_place(staging: Path, output: Path) -> None:
    """Each file replaced whole (a rename in one file system), metrics.json last; the stop
    signals wait until the move is done."""
    files = sorted((p for p in staging.iterdir() if p.is_file()),
                   key=lambda p: p.name == "metrics.json")
    blocked = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
    try:
        for path in files:
            os.replace(path, output / path.name)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def summary_table(document: dict) -> str:
    rows = [("", *document["experiments"].keys())]

    def add(label, fn):
        rows.append((label, *[fn(m) for m in document["experiments"].values()]))
    add("outcome", lambda m: m["outcome"] + (f" ({m['abort_reason']})" if m["abort_reason"]
                                             else ""))
    add("loading_ok", lambda m: str(m["loading_ok"]))
    add("ee_error_mm rms / max", lambda m: f"{m['ee_error_mm']['rms']:.2f} / "
                                           f"{m['ee_error_mm']['max']:.2f}")
    add("min_clearance_mm", lambda m: f"{m['min_clearance_mm']}")
    add("contact", lambda m: str(m["contact"]) + _first_contact(m))
    add("theta_true", lambda m: _theta_str(m["theta_true"]))
    add("theta_hat", lambda m: _theta_str(m["theta_hat"]))
    add("theta_settle_s", lambda m: str(m["theta_settle_s"]))
    add("angle_rmse_deg", lambda m: str(m["angle_rmse_deg"]))
    add("prediction_rmse_deg", lambda m: str(m["prediction_rmse_deg"]))
    add("hold_rmse_deg", lambda m: str(m["hold_rmse_deg"]))
    add("frames cap/proc/drop", lambda m: "/".join(str(v) for v in m["frames"].values()))
    add("estimator_ms med / p99", lambda m: f"{m['estimator_ms']['median']:.2f} / "
                                            f"{m['estimator_ms']['p99']:.2f}")
    add("realtime_factor", lambda m: f"{m['realtime_factor']:.3f}")
    widths = [max(len(str(r[i])) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True))
                     for r in rows)


def _first_contact(m: dict) -> str:
    """ (N times, first at T s: ROBOT / TROLLEY, D mm deep)" ("" without contact)."""
    if not m.get("contact_events"):
        return ""
    e = m["contact_events"][0]
    return (f" ({m['contact_count']}x, first {e['start_s']:.3f}-{e['end_s']:.3f} s: "
            f"{e['robot']} / {e['trolley']}, {e['depth_mm']:.2f} mm)")


def _theta_str(theta: list[float]) -> str:
    load = f", load {theta[3]:.3f}" if len(theta) > 3 else ""  # the rigid body's theta4
    return (f"({np.degrees(theta[0]):.3f} deg, {np.degrees(theta[1]):.3f} deg, {theta[2]:.4f} m"
            f"{load})")


def main(args: argparse.Namespace) -> int:
    """`drake-swing simulate`: checks every overlay, runs, prints the table."""
    if args.jobs < 1:
        raise ScenarioError(f"--jobs {args.jobs}: must be >= 1")
    if args.experiment == "scenario":
        return _main_scenario_alone(args)
    names = list(EXPERIMENTS) if args.experiment == "both" else [args.experiment]
    for name in names:  # validate every overlay before the first long run
        files = [EXPERIMENTS[name]] + ([args.scenario] if args.scenario else [])
        load_scenario(files, args.scenario_text)
    document = run_experiments(names, args.scenario, args.scenario_text, args.output,
                   progress=not args.no_progress, record_meshcat=not args.no_meshcat,
                   jobs=args.jobs)
    print(summary_table(document))
    print(f"results in {args.output}/")
    return 0 if all(m["loading_ok"] for m in document["experiments"].values()) else 1


def _main_scenario_alone(args: argparse.Namespace) -> int:
    """`--experiment scenario`: the --scenario file alone on the base scenario (no built-in
    experiment under it), e.g. a sweep trial's full scenario.yaml, reproduced on its own."""
    if args.scenario is None:
        raise ScenarioError("--experiment scenario needs --scenario FILE")
    name = args.scenario.stem
    scenario = load_scenario([args.scenario], args.scenario_text)
    metrics, _ = run_experiment(name, scenario, args.output, progress=not args.no_progress,
                                record_meshcat=not args.no_meshcat)
    document = {"experiments": {name: asdict(metrics)}}
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "metrics.json").write_text(json.dumps(document, indent=2))
    print(summary_table(document))
    print(f"results in {args.output}/")
    return 0 if metrics.loading_ok else 1
