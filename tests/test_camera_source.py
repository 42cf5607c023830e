"""The camera source: trigger timing, jitter, latency, drops, noise, determinism."""

import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import ImageRgba8U

from drake_swing.systems.camera_source import CameraFaultConfig, CameraSource, CameraTimingConfig

TICK = 0.001
IDEAL = CameraTimingConfig(rate_hz=35.0, jitter_std_s=0.0, latency_mean_s=0.0, latency_std_s=0.0,
                           drop_probability=0.0, noise_std=0.0)


def _image(grey: int) -> ImageRgba8U:
    image = ImageRgba8U(64, 48)
    image.mutable_data[:] = grey
    image.mutable_data[:, :, 3] = 255
    return image


class _Ramp(LeafSystem):
    """An image whose grey level is 10 + 100 t: every frame differs from the one before."""

    def __init__(self):
        super().__init__()
        self.DeclareAbstractOutputPort("rgba", lambda: AbstractValue.Make(_image(0)), self._calc)

    def _calc(self, context, output):
        output.set_value(_image(int(10 + 100 * context.get_time())))


def _run(timing: CameraTimingConfig, duration: float, seed: int = 0, cameras: int = 2,
         faults=None, moving=False):
    """Simulates the source; returns every distinct delivered frame, and the final stats."""
    builder = DiagramBuilder()
    names = [f"cam{i}" for i in range(cameras)]
    dut = builder.AddNamedSystem("dut", CameraSource(names, timing, TICK, seed, faults))
    for i, name in enumerate(names):
        source = builder.AddSystem(_Ramp() if moving else ConstantValueSource(
            AbstractValue.Make(_image(100 + 20 * i))))
        builder.Connect(source.get_output_port(), dut.GetInputPort(f"{name}_rgba"))
    simulator = Simulator(builder.Build())
    context = dut.GetMyContextFromRoot(simulator.get_context())
    frames, seen = [], set()
    for t in np.arange(TICK, duration, TICK):
        simulator.AdvanceTo(t)
        frame = dut.GetOutputPort("frame").Eval(context)
        if frame is not None and frame.seq not in seen:
            seen.add(frame.seq)
            frames.append((t, frame))
    return frames, dut.GetOutputPort("stats").Eval(context)


def test_ideal_camera_triggers_on_the_tick_grid():
    frames, stats = _run(IDEAL, 1.0)
    seqs = [f.seq for _, f in frames]
    assert seqs == list(range(len(seqs)))
    t_acq = np.array([f.t_acquired for _, f in frames])
    # With T = 1/35 s not a whole number of ticks, each interval rounds up to the next tick.
    intervals = np.diff(t_acq)
    assert np.all(intervals >= 1 / 35 - 1e-9) and np.all(intervals <= 1 / 35 + TICK + 1e-9)
    np.testing.assert_allclose(t_acq / TICK, np.round(t_acq / TICK), atol=1e-6)
    for t_seen, frame in frames:
        assert frame.t_delivered == frame.t_acquired
        assert t_seen - frame.t_acquired <= TICK + 1e-9  # visible on the next poll at the latest
        assert [im.shape for im in frame.images] == [(48, 64), (48, 64)]
        assert frame.images[0][0, 0] == 100 and frame.images[1][0, 0] == 120
        assert not frame.images[0].flags.writeable
    assert stats[0] == len(frames) + (stats[0] - stats[1])
    assert stats[2] == 0


def test_jitter_and_latency_statistics():
    timing = dataclasses.replace(IDEAL, jitter_std_s=0.003, latency_mean_s=0.030,
                                 latency_std_s=0.004)
    frames, stats = _run(timing, 12.0, cameras=1)
    t_acq = np.array([f.t_acquired for _, f in frames])
    t_del = np.array([f.t_delivered for _, f in frames])
    intervals = np.diff(t_acq)
    n = len(intervals)
    assert n > 350
    # Intervals are quantised to the tick: mean T + tick/2 on average, std sqrt(s^2 + tick^2/12).
    assert np.mean(intervals) == pytest.approx(1 / 35 + TICK / 2, abs=4 * 0.003 / np.sqrt(n))
    assert np.std(intervals) == pytest.approx(np.hypot(0.003, TICK / np.sqrt(12)), rel=0.15)
    latency = t_del - t_acq
    assert np.mean(latency) == pytest.approx(0.030, abs=0.002)
    assert 0.002 < np.std(latency) < 0.006
    assert np.all(np.diff(t_del) >= 0.0), "frames must arrive in acquisition order"
    assert stats[1] <= stats[0]


def test_drop_probability():
    timing = dataclasses.replace(IDEAL, drop_probability=0.2)
    frames, stats = _run(timing, 6.0, cameras=2)
    images = [im for _, f in frames for im in f.images]
    dropped = sum(im is None for im in images)
    n = len(images)
    assert abs(dropped / n - 0.2) < 4 * np.sqrt(0.2 * 0.8 / n)
    assert stats[2] >= dropped  # counted at capture, a few may still be in flight


def test_noise_level_and_determinism():
    timing = dataclasses.replace(IDEAL, noise_std=3.0)
    frames_a, _ = _run(timing, 0.2, seed=4)
    frames_b, _ = _run(timing, 0.2, seed=4)
    frames_c, _ = _run(timing, 0.2, seed=5)
    image = frames_a[0][1].images[0].astype(float)
    assert np.mean(image) == pytest.approx(100.0, abs=0.2)
    assert np.std(image) == pytest.approx(3.0, rel=0.1)
    for (_, a), (_, b) in zip(frames_a, frames_b, strict=True):
        assert a.t_acquired == b.t_acquired
        np.testing.assert_array_equal(a.images[0], b.images[0])
    assert not np.array_equal(frames_a[0][1].images[0], frames_c[0][1].images[0])
    # Two cameras of one frame get different noise.
    a0, a1 = frames_a[0][1].images
    assert not np.array_equal(a0.astype(int) - 100, a1.astype(int) - 120)


def test_blackout_delivers_no_image_from_that_camera_in_its_window():
    fault = CameraFaultConfig(camera="cam1", start_s=0.3, duration_s=0.4, kind="blackout")
    frames, stats = _run(IDEAL, 1.0, faults=[fault])
    for _, f in frames:
        inside = fault.active(f.t_acquired)
        assert (f.images[1] is None) == inside
        assert f.images[0] is not None
    assert stats[2] == sum(fault.active(f.t_acquired) for _, f in frames)


def test_freeze_repeats_the_last_image_with_new_stamps():
    fault = CameraFaultConfig(camera="all", start_s=0.3, duration_s=0.4, kind="freeze")
    frames, _ = _run(IDEAL, 1.0, faults=[fault], moving=True)
    before = [f for _, f in frames if f.t_acquired < 0.3][-1]
    inside = [f for _, f in frames if fault.active(f.t_acquired)]
    after = [f for _, f in frames if f.t_acquired >= 0.7]
    assert len(inside) >= 10
    for f in inside:
        assert f.t_acquired > before.t_acquired
        for camera in (0, 1):
            np.testing.assert_array_equal(f.images[camera], before.images[camera])
    assert after[0].images[0][0, 0] > before.images[0][0, 0] + 30  # live again


def test_delay_adds_latency_to_every_camera_and_keeps_the_order():
    fault = CameraFaultConfig(start_s=0.3, duration_s=0.2, kind="delay", delay_s=0.2)
    frames, _ = _run(IDEAL, 1.2, faults=[fault])
    latency = {round(f.t_acquired, 3): f.t_delivered - f.t_acquired for _, f in frames}
    assert all(abs(v - 0.2) < 1e-9 for t, v in latency.items() if fault.active(t))
    assert all(v == 0.0 for t, v in latency.items() if t < 0.3)
    t_del = [f.t_delivered for _, f in frames]
    assert np.all(np.diff(t_del) >= 0.0)


def test_bad_faults_are_rejected():
    with pytest.raises(ValueError, match="fault"):
        CameraSource(["cam0"], IDEAL, TICK, 0, [CameraFaultConfig(camera="nope")])
    with pytest.raises(ValueError, match="fault"):
        CameraSource(["cam0"], IDEAL, TICK, 0, [CameraFaultConfig(kind="smoke")])


def test_a_tick_with_nothing_to_take_or_deliver_leaves_the_frame_output_cached():
    """Issue 14: the poll runs at the plant rate; on the ticks between frames it leaves the state
    unwritten, so the frame output (and everything that reads it) is not recomputed."""
    calcs = []

    class Counted(CameraSource):
        def _calc_frame(self, context, output):
            calcs.append(context.get_time())
            super()._calc_frame(context, output)

    timing = dataclasses.replace(IDEAL, latency_mean_s=0.01)  # taken and delivered apart
    builder = DiagramBuilder()
    dut = builder.AddNamedSystem("dut", Counted(["cam0"], timing, TICK, 0))
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(_image(100))))
    builder.Connect(source.get_output_port(), dut.GetInputPort("cam0_rgba"))
    simulator = Simulator(builder.Build())
    context = dut.GetMyContextFromRoot(simulator.get_context())
    delivered = set()
    for t in np.arange(TICK, 1.0, TICK):
        simulator.AdvanceTo(t)
        frame = dut.GetOutputPort("frame").Eval(context)
        if frame is not None:
            delivered.add(frame.seq)
    captured = int(dut.GetOutputPort("stats").Eval(context)[0])
    assert len(delivered) >= 30 and captured >= len(delivered)
    # One computation per change of state (a frame taken, a frame delivered) and the first.
    assert len(calcs) <= 2 * captured + 1, (len(calcs), captured)
