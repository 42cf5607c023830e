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


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="drake-swing", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("simulate", help="run the simulated loading station")
    _add_scenario_args(p)
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (overrides simulation.duration_s)")
    p.add_argument("--output", type=Path, default=Path("results"),
                   help="directory for the run's outputs (default: results/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_simulate)

    p = sub.add_parser("diagram", help="write the Graphviz graph of each diagram")
    _add_scenario_args(p)
    p.add_argument("--output", type=Path, default=Path("diagrams"))
    p.set_defaults(func=_diagram)

    p = sub.add_parser("models", help="regenerate models/trolley/trolley.sdf from trolley.yaml")
    p.set_defaults(func=_models)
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
