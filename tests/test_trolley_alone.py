"""benchmarks/trolley_alone.py: the replay of a trolley alone and its approach check."""

from pathlib import Path

import numpy as np

from drake_swing.scenario import load_scenario
from drake_swing.testing.support import load_script

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "trolley_alone.py"


def test_a_trolley_facing_the_robot_is_open_and_one_spun_round_is_not():
    replay = load_script(_PATH).replay
    facing = load_scenario(None, "{trolley: {initial_angles_deg: [0, 0, 0]}}")
    times, yaw, open_ = replay(facing, 1.0)
    assert np.allclose(times[[0, -1]], [0.0, 1.0]) and open_.all()
    assert np.abs(yaw).max() < 1e-6  # nothing turns it: the hook has no torque about z

    # Spun at 90 deg/s: it passes the +40 deg where home leaves the trolley's front (README
    # "Safety") and the check closes from there on.
    spun = load_scenario(None, "{trolley: {initial_angles_deg: [0, 0, 0], "
                               "initial_rates_deg_s: [0, 0, 90]}}")
    times, yaw, open_ = replay(spun, 1.0)
    assert 85.0 < yaw[-1] <= 90.0  # the hook's damping hardly slows it
    assert open_[times < 0.3].all() and not open_[times > 0.6].any()
    first_closed = times[np.argmin(open_)]
    assert 40.0 < np.interp(first_closed, times, yaw) < 50.0  # 0.1 s samples: 9 deg apart
