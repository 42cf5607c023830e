"""`drake-swing models`: regenerates the trolley SDF from its geometry description."""

import argparse

from drake_swing.math.trolley import write_sdf


def main(args: argparse.Namespace) -> int:
    """Writes models/trolley/trolley.sdf from models/trolley/trolley.yaml, prints the path."""
    print(write_sdf())
    return 0
