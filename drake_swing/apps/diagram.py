"""Export the project's diagrams as Graphviz (`drake-swing diagram`); diagrams/ is generated.

Drake names Graphviz nodes after system ids, which come from a process-wide counter; they are
renumbered here in order of first appearance, and edges (listed in no fixed order) are sorted,
so the same code always writes the same files and a test can tell when diagrams/ is stale.
"""

import argparse
import re
import shutil
import subprocess
from pathlib import Path

from pydrake.systems.framework import Diagram

from drake_swing.apps.output import check_output_dir, replace_file
from drake_swing.scenario import Scenario, load_scenario

# Where Drake's Graphviz output uses a system id: `digraph _ID`, `clusterID...`, `clustersID...`,
# and node names `sID` (then `in`, `out`, a port after `:`, or the end of the name).
_NODE = re.compile(
    r"(digraph _|\bclusters|\bcluster|\bs)(\d+)(?=in\b|out\b|diagram\b|subsystems\b|:|\s|\[|;|$)",
    re.MULTILINE)


def stable_graphviz(diagram: Diagram, max_depth: int = 1) -> str:
    """`GetGraphvizString` with system ids renumbered 1, 2, ... in order of appearance."""
    renumber: dict[str, int] = {}

    def replace(match: re.Match) -> str:
        new = renumber.setdefault(match.group(2), len(renumber) + 1)
        return f"{match.group(1)}{new}"

    lines = _NODE.sub(replace, diagram.GetGraphvizString(max_depth=max_depth)).split("\n")
    # Drake lists the edges of a diagram in no fixed order: sort each run of edge lines.
    out, run = [], []
    for line in lines + [""]:
        if "->" in line:
            run.append(line)
            continue
        out += sorted(run) + [line]
        run = []
    return "\n".join(out[:-1])


def project_diagrams(scenario: Scenario) -> list[Diagram]:
    """Every diagram the project builds: the Figure 3 loop, its world, the open-loop world."""
    from drake_swing.stations.loading_station import build_loading_station
    from drake_swing.stations.simulated_world import build_open_loop, build_world

    world = build_world(scenario)
    station = build_loading_station(scenario, world.diagram,
                                    [world.cameras[c.name] for c in scenario.cameras],
                                    world.geometry)
    open_loop, _ = build_open_loop(scenario)
    return [station.diagram, world.diagram, open_loop]


def write_diagrams(scenario: Scenario, output: Path) -> list[Path]:
    """Writes `<name>.dot` (and `.svg` when Graphviz `dot` is on PATH) for each diagram.

    `output` is checked before the diagrams are built; each file is replaced whole (an
    interrupted run leaves the previous version, never half a file)."""
    check_output_dir(output)
    output.mkdir(parents=True, exist_ok=True)
    written = []
    for diagram in project_diagrams(scenario):
        path = output / f"{diagram.get_name()}.dot"
        replace_file(path, stable_graphviz(diagram))
        written.append(path)
        if shutil.which("dot"):
            svg = path.with_suffix(".svg")
            partial = svg.with_name(f".{svg.name}.partial")
            subprocess.run(["dot", "-Tsvg", str(path), "-o", str(partial)], check=True)
            partial.replace(svg)
            written.append(svg)
    return written


def main(args: argparse.Namespace) -> int:
    """`drake-swing diagram`: writes every diagram, prints the paths."""
    scenario = load_scenario(args.scenario, args.scenario_text)
    for path in write_diagrams(scenario, args.output):
        print(path)
    return 0
