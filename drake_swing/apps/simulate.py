"""`drake-swing simulate`: the paper's part-loading experiment (section 5.3) in simulation.

Each experiment runs the Figure 6 program in the closed loop of drake_swing.stations.loading_station
around the simulated world: step 1 estimates theta until `estimator.cutoff_s`, step 2 starts
tracking at `program.start_s`, step 3 approaches T1, step 4 loads the cylinder onto the hook
and unloads it (eq. 36). The run is logged at the robot rate and scored against ground truth.

Ground truth for a rigid trolley (drake_swing.math.trolley): theta1, theta2 are minus its
equilibrium joint angles (at rest phi = -theta, eq. 11), theta3 is its equivalent pendulum
length L_eq = I_a / (m d) about the axis it swings about (the larger initial deviation from
rest; at rest, where theta3 is not identifiable, about y).

Metrics (metrics.json, per experiment): see `Metrics`. The tool point E (frame
`cylinder_mouth`) is compared with its reference in the *true* trolley frame, p_BE =
X_WB_true^-1 p_WE against the program's X_BE(t), so every error of the chain (estimate,
prediction, filter, IK, servo) counts.
"""

import argparse
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import Simulator
from tqdm import tqdm

from drake_swing.resources import scenario_file
from drake_swing.scenario import Scenario, ScenarioError, load_scenario
from drake_swing.stations.loading_station import LoadingStation, simulated_station
from drake_swing.stations.simulated_world import World
from drake_swing.stations.ur5 import TOOL_FRAME

EXPERIMENTS = {"stationary": scenario_file("stationary.yaml"),
               "moving": scenario_file("moving.yaml")}
SETTLE_TOLERANCE = (np.radians(0.1), np.radians(0.1), 0.02)  # rad, rad, relative
LOADING_TOLERANCE_MM = 6.0  # paper 5.3: 22 mm bore over the hook


@dataclass
class Metrics:
    theta_true: list[float]  # theta1 rad, theta2 rad, theta3 m
    theta_hat: list[float]  # at the cut-off
    theta_settle_s: list[float | None]  # last entry into tolerance before the cut-off
    angle_rmse_deg: list[float]  # estimate vs truth at the camera rate, after the cut-off
    prediction_rmse_deg: list[float]  # predictor vs truth at 125 Hz, after the cut-off
    hold_rmse_deg: list[float]  # zero-order hold of the latest estimate, same samples
    ee_error_mm: dict  # rms, max of |p_BE - p_BE_desired| during step 4
    min_clearance_mm: float  # signed distance cylinder <-> trolley during step 4
    contact: bool  # any contact between robot and trolley during the run
    loading_ok: bool
    frames: dict  # captured, processed, dropped (images)
    estimator_ms: dict  # median, p99 of the wall-clock time per filter step
    realtime_factor: float  # simulated / wall-clock seconds
    sim_time_s: float
    wall_time_s: float


def theta_true(world: World, scenario: Scenario) -> np.ndarray:
    mp = world.mass_properties
    phi_eq = mp.equilibrium_angles()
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
        self.robot_bodies = set(plant.GetBodyIndices(world.robot))
        self.trolley_bodies = set(plant.GetBodyIndices(world.trolley))

    def clearance(self, query) -> float:
        """Smallest signed distance between cylinder and trolley (m), +inf beyond 0.1 m."""
        best = np.inf
        for pair in query.ComputeSignedDistancePairwiseClosestPoints(0.1):
            ids = {pair.id_A, pair.id_B}
            if ids & self.cylinder and ids & self.trolley:
                best = min(best, pair.distance)
        return best

    def touching(self, contact_results) -> bool:
        for i in range(contact_results.num_point_pair_contacts()):
            info = contact_results.point_pair_contact_info(i)
            bodies = {info.bodyA_index(), info.bodyB_index()}
            if bodies & self.robot_bodies and bodies & self.trolley_bodies:
                return True
        return False


def run_experiment(name: str, scenario: Scenario, output: Path | None, progress: bool = True,
                   record_meshcat: bool = True) -> tuple[Metrics, dict]:
    meshcat = Meshcat(MeshcatParams(host="localhost")) if record_meshcat else None
    world, station, simulator = simulated_station(scenario, meshcat)
    simulator.Initialize()
    if meshcat is not None:
        meshcat.StartRecording(frames_per_second=30.0, set_visualizations_while_recording=False)

    log = _record(name, scenario, world, station, simulator, progress)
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


def _record(name: str, scenario: Scenario, world: World, station: LoadingStation,
            simulator: Simulator, progress: bool) -> dict:
    context = simulator.get_context()
    wd = station.world
    wc = wd.GetMyContextFromRoot(context)
    ec = station.estimator.GetMyContextFromRoot(context)
    pc = station.predictor.GetMyContextFromRoot(context)
    tc = station.trajectory.GetMyContextFromRoot(context)
    plant_context = world.plant.GetMyContextFromRoot(context)
    tool = world.plant.GetFrameByName(TOOL_FRAME)
    contacts = _Contacts(world)
    program = station.program
    period = scenario.robot.servo.period_s
    duration = program.start_s + program.program.t_end + 1.0
    rows, frames, clearance, touched = [], [], [], False
    last_seq = -1
    start = time.perf_counter()
    steps = np.arange(period, duration + 1e-9, period)
    with tqdm(total=len(steps), disable=not progress, unit="step", desc=name,
              position=list(EXPERIMENTS).index(name) if name in EXPERIMENTS else 0,
              bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} "
                         "[{elapsed}<{remaining}]") as bar:
        for t in steps:
            simulator.AdvanceTo(t)
            truth = wd.GetOutputPort("trolley_state").Eval(wc)
            X_WB = wd.GetOutputPort("X_WB").Eval(wc)
            p_WE = tool.CalcPoseInWorld(plant_context).translation()
            est = station.estimator.estimator_state(ec)
            x_pred = pc.get_continuous_state_vector().CopyToVector()
            t_prog = t - program.start_s
            start_pose = station.trajectory.X_BE_start(tc)
            X_BE_des = (program.program.X_BE(t_prog, start_pose, program.T1, program.T2,
                                             program.steepness)
                        if start_pose is not None else
                        X_WB.inverse() @ program.X_WE_home)
            in4 = program.program.in_step4(t_prog)
            if in4:
                clearance.append(contacts.clearance(wd.GetOutputPort("query_object").Eval(wc)))
            touched = touched or contacts.touching(
                wd.GetOutputPort("contact_results").Eval(wc))
            rows.append(np.r_[t, truth[:3], x_pred[:3], est.x_hat[:3],
                              X_WB.inverse() @ p_WE, X_BE_des.translation(), float(in4)])
            if est.last_seq != last_seq and est.filter is not None:
                last_seq = est.last_seq
                frames.append(np.r_[est.t_frame, est.x_hat[:3], est.filter.theta,
                                    est.compute_ms])
            bar.update(1)
    wall = time.perf_counter() - start
    rows, frames = np.array(rows), np.array(frames)
    stats = wd.GetOutputPort("camera_stats").Eval(wc)
    est = station.estimator.estimator_state(ec)
    return {
        "t": rows[:, 0], "phi_true": rows[:, 1:4], "phi_pred": rows[:, 4:7],
        "phi_hold": rows[:, 7:10], "p_BE": rows[:, 10:13], "p_BE_desired": rows[:, 13:16],
        "step4": rows[:, 16].astype(bool), "t_frame": frames[:, 0], "phi_hat": frames[:, 1:4],
        "theta_hat": frames[:, 4:7], "estimator_ms": frames[:, 7],
        "clearance": np.array(clearance), "contact": np.array(touched),
        "frames": np.array([stats[0], est.processed, stats[2]]),
        "wall_time_s": np.array(wall), "sim_time_s": np.array(duration),
    }


def _rmse_deg(error: np.ndarray) -> list[float]:
    return np.degrees(np.sqrt(np.mean(error**2, axis=0))).round(5).tolist()


def _score(world: World, scenario: Scenario, station: LoadingStation, log: dict) -> Metrics:
    truth = theta_true(world, scenario)
    cutoff = scenario.estimator.cutoff_s
    t_frame, theta = log["t_frame"], log["theta_hat"]
    before = t_frame <= cutoff
    theta_hat = theta[before][-1] if before.any() else theta[0]
    tolerance = np.array(SETTLE_TOLERANCE) * np.array([1.0, 1.0, truth[2]])
    settle = [settle_time(t_frame[before], theta[before, i], truth[i], tolerance[i])
              if before.any() else None for i in range(3)]
    # Truth at the frames' acquisition times (the 125 Hz log is dense enough to interpolate).
    phi_true_at_frames = np.stack([np.interp(t_frame, log["t"], log["phi_true"][:, i])
                                   for i in range(3)], 1)
    after_frames = t_frame > cutoff
    after = log["t"] > cutoff
    step4 = log["step4"]
    ee = np.linalg.norm(log["p_BE"][step4] - log["p_BE_desired"][step4], axis=1) * 1e3
    ee_rms = float(np.sqrt(np.mean(ee**2))) if ee.size else float("nan")
    ee_max = float(ee.max()) if ee.size else float("nan")
    contact = bool(log["contact"])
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
        contact=contact,
        loading_ok=bool(ee_max < LOADING_TOLERANCE_MM and not contact),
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
    """
    parallel = jobs > 1 and len(experiments) > 1
    args = [(name, scenario_file, scenario_text, output, progress, record_meshcat,
             1 if parallel else 0) for name in experiments]
    if parallel:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(min(jobs, len(args)), mp_context=context) as pool:
            results = dict(zip(experiments, pool.map(_run_one, *zip(*args, strict=True)),
                               strict=True))
    else:
        results = {name: _run_one(*a) for name, a in zip(experiments, args, strict=True)}
    document = {"experiments": results}
    output.mkdir(parents=True, exist_ok=True)
    (output / "metrics.json").write_text(json.dumps(document, indent=2))
    return document


def summary_table(document: dict) -> str:
    rows = [("", *document["experiments"].keys())]

    def add(label, fn):
        rows.append((label, *[fn(m) for m in document["experiments"].values()]))
    add("loading_ok", lambda m: str(m["loading_ok"]))
    add("ee_error_mm rms / max", lambda m: f"{m['ee_error_mm']['rms']:.2f} / "
                                           f"{m['ee_error_mm']['max']:.2f}")
    add("min_clearance_mm", lambda m: f"{m['min_clearance_mm']}")
    add("contact", lambda m: str(m["contact"]))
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


def _theta_str(theta: list[float]) -> str:
    return f"({np.degrees(theta[0]):.3f} deg, {np.degrees(theta[1]):.3f} deg, {theta[2]:.4f} m)"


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
