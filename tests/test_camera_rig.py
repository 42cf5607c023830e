"""The simulated camera rig: the simulated world's frames from a process of its own.

The rig's child is started for real (small raster images); nothing here asserts a timing: the
frames are compared by seq with those of the same world simulated in this process, which are
a function of simulated time alone.
"""

import mmap
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from drake_swing.scenario import SimulationConfig, load_scenario
from drake_swing.stations.camera_rig import (
    RING_SLOTS,
    CameraRigError,
    RigFrame,
    SimulatedCameraRig,
    _Ring,
)
from drake_swing.stations.simulated_world import build_world
from drake_swing.testing.support import hard_timeout, small_cameras

SCENARIO = small_cameras(128, 96)  # rendered by the raster, the default
TICK = SimulationConfig().time_step_s  # the rig's poll period (the scenario's default)


def _rig() -> tuple[SimulatedCameraRig, Simulator]:
    scenario = load_scenario(None, SCENARIO)
    dut = SimulatedCameraRig(scenario, scenario.simulation.time_step_s)
    return dut, Simulator(dut)


@pytest.fixture(scope="module")
def rig_run() -> dict:
    """1.5 s of the rig at realtime rate 1, every delivered frame kept."""
    dut, simulator = _rig()
    frames = {}

    def keep(context) -> EventStatus:
        frame = dut.GetOutputPort("frame").Eval(context)
        if frame is not None:
            frames.setdefault(frame.seq, frame)
        return EventStatus.DidNothing()

    simulator.set_monitor(keep)
    simulator.set_target_realtime_rate(1.0)
    try:
        with hard_timeout(90.0):
            dut.start()
            pid = dut.pid
            simulator.Initialize()
            simulator.ResetStatistics()
            simulator.AdvanceTo(1.5)
        stats = dut.GetOutputPort("stats").Eval(simulator.get_context()).copy()
    finally:
        report = dut.close()
    return {"frames": frames, "stats": stats, "report": report, "pid": pid}


def _world_frames(last_seq: int) -> dict:
    """The frames of the same world simulated here, by seq, up to `last_seq`."""
    scenario = load_scenario(None, SCENARIO)
    world = build_world(scenario, hold_home=True)
    simulator = Simulator(world.diagram)
    context = simulator.get_mutable_context()
    world.set_initial_conditions(context, scenario)
    port = world.diagram.GetOutputPort("camera_frame")
    frames = {}
    t = 0.0
    while not frames or max(frames) < last_seq:
        t += scenario.simulation.time_step_s
        simulator.AdvanceTo(t)
        frame = port.Eval(world.diagram.GetMyContextFromRoot(context))
        if frame is not None:
            frames.setdefault(frame.seq, frame)
    return frames


def test_the_rig_delivers_the_simulated_worlds_frames(rig_run) -> None:
    frames = rig_run["frames"]
    assert len(frames) >= 5
    expected = _world_frames(max(frames))
    for seq, frame in frames.items():
        assert frame.camera_names == expected[seq].camera_names
        for got, want in zip(frame.images, expected[seq].images, strict=True):
            assert (got is None) == (want is None)
            if got is not None:
                assert got.shape == (96, 128) and not got.flags.writeable
                np.testing.assert_array_equal(got, want)


def test_frames_come_in_order_stamped_no_later_than_delivered(rig_run) -> None:
    frames = [rig_run["frames"][seq] for seq in sorted(rig_run["frames"])]
    for before, after in zip(frames, frames[1:], strict=False):
        assert after.t_acquired > before.t_acquired
        assert after.t_delivered > before.t_delivered
    assert all(0.0 <= f.t_acquired <= f.t_delivered for f in frames)
    # The latency (25 +- 4 ms) survives the clock mapping; a lag only adds to it.
    delays = [f.t_delivered - f.t_acquired for f in frames]
    assert np.median(delays) >= 0.015
    captured, delivered, _ = rig_run["stats"]
    assert delivered == len(frames)
    assert captured >= frames[-1].seq + 1


def test_close_reports_the_childs_statistics_and_leaves_no_process(rig_run) -> None:
    report = rig_run["report"]
    assert report is not None, "the rig did not answer stop within STOP_TIMEOUT_S"
    assert report["frames_sent"] >= len(rig_run["frames"])
    assert report["sim_time_s"] > 0.0 and report["cpu_s"] > 0.0
    assert report["send_lag_max_ms"] >= report["send_lag_mean_ms"]
    assert not Path(f"/proc/{rig_run['pid']}").exists()


def test_frames_that_arrive_together_deliver_the_newest_and_count_the_rest_dropped() -> None:
    dut, simulator = _rig()
    try:
        with hard_timeout(90.0):
            dut.start()
            simulator.AdvanceTo(0.5 * TICK)  # the first poll: go
            time.sleep(1.0)  # ~35 frames at real time
            simulator.AdvanceTo(1.5 * TICK)  # one more poll
        frame = dut.GetOutputPort("frame").Eval(simulator.get_context())
        _, delivered, dropped = dut.GetOutputPort("stats").Eval(simulator.get_context())
    finally:
        dut.close()
    assert delivered == 1
    assert frame.seq >= 3
    # At least the frames announced before the newest: the child skips none of its own
    # except two delivered within one plant step.
    assert dropped >= len(frame.images) * (frame.seq // 2)


def test_a_rig_that_dies_fails_the_next_poll_naming_it() -> None:
    dut, simulator = _rig()
    try:
        with hard_timeout(90.0):
            dut.start()
            simulator.AdvanceTo(0.5 * TICK)
            os.kill(dut.pid, signal.SIGKILL)
            with pytest.raises(CameraRigError, match="simulated camera rig stopped"):
                # Until the poll sees the death: that is a wall-clock event (the pipe
                # closing), which hard_timeout bounds, not a simulated time.
                while True:
                    simulator.AdvanceTo(simulator.get_context().get_time() + 0.01)
    finally:
        dut.close()


def test_a_slot_overwritten_while_it_is_read_is_a_lost_frame() -> None:
    shapes = [(3, 4), (2, 5)]
    fd = os.memfd_create("test ring")
    try:
        ring = _Ring(fd, shapes, create=True)
        peer = _Ring(fd, shapes)  # the other process's mapping of the same memory
    finally:
        os.close(fd)
    images = (np.arange(12, dtype=np.uint8).reshape(3, 4), None)
    ring.write(3, images)
    got = peer.read(RigFrame(3, 0.0, (True, False)))
    np.testing.assert_array_equal(got[0], images[0])
    assert got[1] is None
    ring.write(3 + RING_SLOTS, (np.zeros((3, 4), np.uint8), np.ones((2, 5), np.uint8)))
    assert peer.read(RigFrame(3, 0.0, (True, False))) is None  # its slot holds a newer frame
    assert peer.read(RigFrame(4, 0.0, (True, True))) is None  # never written
    assert isinstance(ring.memory, mmap.mmap)
    ring.close()
    peer.close()
