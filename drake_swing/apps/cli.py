"""The `drake-swing` command line: argument parsing only; each command is the `main(args)` of
the app module named for it (drake_swing.apps.simulate, .world, .run, .scenario, .diagram,
.models, .calibrate, .sweep).

Exit codes: 0 done, 1 the command failed (one line on stderr), 2 a bad argument, scenario or
output location (one line naming it and the fix, before any work), 128 + N on signal N: 130
for Ctrl-C (SIGINT), 143 for SIGTERM, 129 for SIGHUP, again one line and no traceback
(`drake-swing run` stops the robot first, drake_swing.apps.run). `--output` is checked before
the command starts (drake_swing.apps.output): a writable directory or one that can be created,
for calibrate a file in one.
"""

import argparse
import importlib
import signal
import sys
from pathlib import Path

from drake_swing.apps.output import OutputError, check_output_dir
from drake_swing.scenario import ScenarioError

# Commands whose --output is a directory they write into.
_WRITES_OUTPUT_DIR = ("simulate", "world", "diagram", "run")


class _Signalled(BaseException):  # noqa: N818  (like KeyboardInterrupt, for SIGTERM/SIGHUP)
    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_signalled(signum: int, frame: object) -> None:
    raise _Signalled(signum)


def _add_scenario_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", type=Path, default=None,
                        help="YAML scenario file overlaid on the defaults (`drake-swing scenario` "
                             "prints them)")
    parser.add_argument("--scenario_text", default=None,
                        help="YAML text overlaid last, e.g. \"{random_seed: 3}\"")


def _command(module: str):
    """The `main(args)` of drake_swing.apps.MODULE, imported when the command runs."""
    def call(args: argparse.Namespace) -> int:
        return importlib.import_module(f"drake_swing.apps.{module}").main(args)
    return call


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drake-swing", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="the part-loading experiments of paper 5.3")
    _add_scenario_args(p)
    p.add_argument("--experiment", choices=["stationary", "moving", "both", "scenario"],
                   default="both", help="scenario: only the --scenario file on the base (e.g. "
                                        "a sweep trial's scenario.yaml), named after the file")
    p.add_argument("--output", type=Path, default=Path("results"),
                   help="directory for metrics, logs, plots (default: results/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-meshcat", action="store_true", help="skip the Meshcat recording")
    p.add_argument("--jobs", type=int, default=2,
                   help="experiments run in parallel processes (default 2: one per core)")
    p.set_defaults(func=_command("simulate"))

    p = sub.add_parser("world", help="the simulated world alone: robot at home, trolley swinging")
    _add_scenario_args(p)
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (overrides simulation.duration_s)")
    p.add_argument("--output", type=Path, default=Path("results"),
                   help="directory for world_summary.json (default: results/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_command("world"))

    p = sub.add_parser("run", help="the loading station on a real UR5 (ur_rtde) and cameras")
    _add_scenario_args(p)
    p.add_argument("--robot-ip", required=True, help="the UR controller's address")
    p.add_argument("--camera", required=True, metavar="SPEC",
                   help="sim[:PRIORITY] (the simulated cameras, their process at SCHED_FIFO "
                        "66 or PRIORITY 1-69, 0 for normal scheduling) | replay:DIR | "
                        "opencv:SPEC[,SPEC] (device index, video file or GStreamer pipeline "
                        "per scenario camera)")
    p.add_argument("--duration", type=float, required=True,
                   help="simulated seconds (wall-clock seconds at realtime rate 1)")
    p.add_argument("--output", type=Path, default=None,
                   help="directory for run_summary.json (and the recording with --record)")
    p.add_argument("--record", action="store_true",
                   help="record frames and q_measured to OUTPUT/recording (for replay:DIR)")
    p.add_argument("--move-home", action="store_true",
                   help="moveJ to robot.home_q_deg before starting")
    p.set_defaults(func=_command("run"))

    p = sub.add_parser("scenario", help="print the whole scenario (defaults and overlays) as YAML")
    _add_scenario_args(p)
    p.set_defaults(func=_command("scenario"))

    p = sub.add_parser("diagram", help="write the Graphviz graph of each diagram")
    _add_scenario_args(p)
    p.add_argument("--output", type=Path, default=Path("diagrams"))
    p.set_defaults(func=_command("diagram"))

    p = sub.add_parser("models", help="regenerate models/trolley/trolley.sdf from trolley.yaml")
    p.set_defaults(func=_command("models"))

    p = sub.add_parser("calibrate", help="camera intrinsics and fixed-camera poses from chessboard "
                                         "images on the end effector "
                                         "(drake_swing.calibration.chessboard)")
    p.add_argument("--images", type=Path, required=True,
                   help="directory with calibration.json and the images it lists")
    p.add_argument("--output", type=Path, required=True, help="camera file to write (YAML)")
    p.set_defaults(func=_command("calibrate"))

    p = sub.add_parser("sweep", help="randomized closed-loop trials over a space file: outcome "
                                     "rates with confidence intervals (locally or on Ray)")
    p.add_argument("--space", type=Path, required=True,
                   help="space file (YAML), e.g. drake_swing/scenarios/sweeps/envelope.yaml")
    p.add_argument("--trials", type=int, required=True, help="number of trials N")
    p.add_argument("--output", type=Path, required=True,
                   help="directory for trials/, trials.csv, summary.json and plots")
    p.add_argument("--seed", type=int, default=0,
                   help="trial K's scenario is a function of (seed, K) only (default 0)")
    p.add_argument("--jobs", type=int, default=None,
                   help="local worker processes (default: the number of cores); with "
                        "--ray local, the CPUs of the local Ray runtime")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the trials as Ray tasks: auto | HOST:PORT (an existing cluster) | "
                        "local (a runtime started here); needs drake-swing[ray]")
    p.add_argument("--resume", action="store_true",
                   help="complete the sweep in --output: run only the missing trials")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_command("sweep"))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = make_parser().parse_args(argv)
    previous = {s: signal.signal(s, _raise_signalled) for s in (signal.SIGTERM, signal.SIGHUP)}
    try:
        if args.command in _WRITES_OUTPUT_DIR and getattr(args, "output", None) is not None:
            check_output_dir(args.output)
        elif args.command == "calibrate":
            if args.output.is_dir():
                raise OutputError(f"--output {args.output} is a directory: give the camera "
                                  f"file to write, e.g. {args.output / 'cameras.yaml'}")
            check_output_dir(args.output.parent, f"--output {args.output}: its directory")
        return args.func(args)
    except (ScenarioError, OutputError) as e:
        print(f"drake-swing {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drake-swing {args.command}: interrupted (SIGINT)", file=sys.stderr)
        return 128 + signal.SIGINT
    except _Signalled as e:
        print(f"drake-swing {args.command}: interrupted ({e})", file=sys.stderr)
        return 128 + e.signum
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


if __name__ == "__main__":
    sys.exit(main())
