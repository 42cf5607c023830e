"""The `drake-swing` command line: thin argument parsing over the modules' `run` functions."""

import argparse
import sys
from pathlib import Path

from drake_swing.scenario import ScenarioError, load_scenario


def _add_scenario_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", type=Path, default=None,
                        help="YAML scenario file overlaid on examples/station.yaml")
    parser.add_argument("--scenario_text", default=None,
                        help="YAML text overlaid last, e.g. \"{random_seed: 3}\"")


def _simulate(args: argparse.Namespace) -> int:
    from drake_swing.experiment import EXPERIMENTS, run, summary_table

    if args.jobs < 1:
        raise ScenarioError(f"--jobs {args.jobs}: must be >= 1")
    names = list(EXPERIMENTS) if args.experiment == "both" else [args.experiment]
    for name in names:  # validate every overlay before the first long run
        files = [EXPERIMENTS[name]] + ([args.scenario] if args.scenario else [])
        load_scenario(files, args.scenario_text)
    document = run(names, args.scenario, args.scenario_text, args.output,
                   progress=not args.no_progress, record_meshcat=not args.no_meshcat,
                   jobs=args.jobs)
    print(summary_table(document))
    print(f"results in {args.output}/")
    return 0 if all(m["loading_ok"] for m in document["experiments"].values()) else 1


def _world(args: argparse.Namespace) -> int:
    from drake_swing.simulate import run

    scenario = load_scenario(args.scenario, args.scenario_text)
    if args.duration is not None:
        if args.duration <= 0:
            raise ScenarioError(f"--duration {args.duration}: must be > 0 s")
        scenario.simulation.duration_s = args.duration
    summary = run(scenario, args.output, progress=not args.no_progress)
    width = max(len(k) for k in vars(summary))
    for key, value in vars(summary).items():
        print(f"{key:<{width}}  {value:.4g}" if isinstance(value, float) else
              f"{key:<{width}}  {value}")
    return 0


def _run(args: argparse.Namespace) -> int:
    from drake_swing.run import RunFailed, run

    scenario = load_scenario(args.scenario, args.scenario_text)
    if args.duration <= 0:
        raise ScenarioError(f"--duration {args.duration}: must be > 0 s")
    try:
        run(scenario, args.robot_ip, args.camera, args.duration, args.output,
            move_home=args.move_home, record=args.record)
    except RunFailed as e:
        print(f"drake-swing run: {e}", file=sys.stderr)
        return 1
    return 0


def _diagram(args: argparse.Namespace) -> int:
    from drake_swing.diagrams import write_diagrams

    scenario = load_scenario(args.scenario, args.scenario_text)
    for path in write_diagrams(scenario, args.output):
        print(path)
    return 0


def _models(args: argparse.Namespace) -> int:
    from drake_swing.trolley import write_sdf

    print(write_sdf())
    return 0


def _calibrate(args: argparse.Namespace) -> int:
    from drake_swing.calibration import run

    try:
        calibrations = run(args.images, args.output)
    except ValueError as e:  # bad images, manifest or poses: the message names the file and fix
        print(f"drake-swing calibrate: {e}", file=sys.stderr)
        return 2
    for c in calibrations:
        p_WC = ", ".join(f"{x:.4f}" for x in c.X_WC.translation())
        print(f"{c.name}: {len(c.images_used)} images, fx fy {c.K[0, 0]:.2f} {c.K[1, 1]:.2f}, "
              f"cx cy {c.K[0, 2]:.2f} {c.K[1, 2]:.2f} px, p_WC ({p_WC}) m; reprojection RMS "
              f"Zhang {c.zhang_rms_px:.3f}, Park-Martin chain {c.handeye_rms_px:.3f}, "
              f"refined chain {c.refined_rms_px:.3f} px")
    print(f"camera file: {args.output}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drake-swing", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="the part-loading experiments of paper 5.3")
    _add_scenario_args(p)
    p.add_argument("--experiment", choices=["stationary", "moving", "both"], default="both")
    p.add_argument("--output", type=Path, default=Path("results"),
                   help="directory for metrics, logs, plots (default: results/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-meshcat", action="store_true", help="skip the Meshcat recording")
    p.add_argument("--jobs", type=int, default=2,
                   help="experiments run in parallel processes (default 2: one per core)")
    p.set_defaults(func=_simulate)

    p = sub.add_parser("world", help="the simulated world alone: robot at home, trolley swinging")
    _add_scenario_args(p)
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (overrides simulation.duration_s)")
    p.add_argument("--output", type=Path, default=Path("results"),
                   help="directory for world_summary.json (default: results/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_world)

    p = sub.add_parser("run", help="the loading station on a real UR5 (ur_rtde) and cameras")
    _add_scenario_args(p)
    p.add_argument("--robot-ip", required=True, help="the UR controller's address")
    p.add_argument("--camera", required=True, metavar="SPEC",
                   help="sim | replay:DIR | opencv:SPEC[,SPEC] (device index, video file or "
                        "GStreamer pipeline per scenario camera)")
    p.add_argument("--duration", type=float, required=True,
                   help="simulated seconds (wall-clock seconds at realtime rate 1)")
    p.add_argument("--output", type=Path, default=None,
                   help="directory for run_summary.json (and the recording with --record)")
    p.add_argument("--record", action="store_true",
                   help="record frames and q_measured to OUTPUT/recording (for replay:DIR)")
    p.add_argument("--move-home", action="store_true",
                   help="moveJ to robot.home_q_deg before starting")
    p.set_defaults(func=_run)

    p = sub.add_parser("diagram", help="write the Graphviz graph of each diagram")
    _add_scenario_args(p)
    p.add_argument("--output", type=Path, default=Path("diagrams"))
    p.set_defaults(func=_diagram)

    p = sub.add_parser("models", help="regenerate models/trolley/trolley.sdf from trolley.yaml")
    p.set_defaults(func=_models)

    p = sub.add_parser("calibrate", help="camera intrinsics and fixed-camera poses from chessboard "
                                         "images on the end effector (drake_swing.calibration)")
    p.add_argument("--images", type=Path, required=True,
                   help="directory with calibration.json and the images it lists")
    p.add_argument("--output", type=Path, required=True, help="camera file to write (YAML)")
    p.set_defaults(func=_calibrate)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"drake-swing: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
