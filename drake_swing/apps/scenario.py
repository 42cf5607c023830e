"""`drake-swing scenario`: the whole scenario a run would use, as YAML.

The defaults of the typed scenario (drake_swing.scenario) with the given overlays applied; the
output is itself a scenario file, e.g. to edit and run with `--scenario`.
"""

import argparse

from drake_swing.scenario import dump_scenario, load_scenario


def main(args: argparse.Namespace) -> int:
    """Prints the resolved scenario."""
    print(dump_scenario(load_scenario(args.scenario, args.scenario_text)), end="")
    return 0
