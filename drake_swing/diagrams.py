"""Export the project's diagrams as Graphviz (`drake-swing diagram`); diagrams/ is generated."""

import shutil
import subprocess
from pathlib import Path

from drake_swing.scenario import Scenario


def write_diagrams(scenario: Scenario, output: Path) -> list[Path]:
    """Writes `<name>.dot` (and `.svg` when Graphviz `dot` is on PATH) for each diagram."""
    from drake_swing.simulate import build_open_loop

    output.mkdir(parents=True, exist_ok=True)
    diagram, world = build_open_loop(scenario)
    written = []
    for d, depth in ((diagram, 1), (world.diagram, 1)):
        path = output / f"{d.get_name()}.dot"
        path.write_text(d.GetGraphvizString(max_depth=depth))
        written.append(path)
        if shutil.which("dot"):
            svg = path.with_suffix(".svg")
            subprocess.run(["dot", "-Tsvg", str(path), "-o", str(svg)], check=True)
            written.append(svg)
    return written
