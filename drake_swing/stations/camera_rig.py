"""The simulated cameras of a dry run, in a process of their own (`drake-swing run --camera sim`).

Real cameras are hardware of their own: they expose and deliver frames whatever the control
loop is doing. In the loop's process the simulated world (the trolley's plant, the renderer,
the camera source) took the loop's core from it: at 1024 x 768 the dry run kept 0.61 of real
time on an idle machine (README "Live run"). So the world runs in a child process, on the other
core, and the loop receives its frames as it would a live camera's.

The child (``python -m drake_swing.stations.camera_rig FD RING_FD PRIORITY``, started by
`SimulatedCameraRig.start`) builds drake_swing.stations.simulated_world.build_world(scenario,
hold_home=True): the trolley swinging from the scenario's initial state, the simulated robot at
home with its joints locked (it never follows the real one, so the simulated trolley never
feels the real tool), the cameras rendering with `simulation.renderer`. It simulates its first
step (which renders frame 0), says ``ready`` and waits. At the rig's first poll the parent says
``go``; that instant is the child's t = 0. It then simulates as fast as it can up to the next
frame its CameraSource delivers, waits for the wall clock to reach that frame's delivery time
(t = 0 plus its t_delivered) and sends it, stamped with the CLOCK_MONOTONIC instant of its
acquisition (t = 0 plus its t_acquired). Pacing at each frame, not at each plant step as
Drake's realtime rate does, saves the rig a tenth of a core. The camera timing, drops, noise and
`camera_faults` are the CameraSource's, seeded by the scenario's random_seed as in `simulate`.
OpenCV runs on one thread there: its pool cost a sixth more CPU for the same images. The
child runs at SCHED_FIFO `rt_priority` (``--camera sim`` gives RIG_DEFAULT_PRIORITY, above the
run's background filter step and below its control loop; ``sim:PRIORITY`` another, ``sim:0``
normal scheduling; `_scheduling` says why).

The parent maps the stamps to its simulated time as OpenCvCameraSource does (the offset
t_sim - t_monotonic taken at the first poll): a frame is delivered at the first poll after it
arrived, with t_delivered that poll's time and t_acquired its stamp, clamped to t_delivered.
When several frames arrived since the last poll (the loop fell behind), the newest is delivered
and the images of the others count as dropped. The child's seq is kept, so the estimator counts
skipped frames as it does for any source.

A child that dies or fails (its message names the cause) makes the next poll raise
`CameraRigError`, which ends the run with the robot stopped first. The child runs in its own
session and ignores SIGINT, SIGTERM and SIGHUP (the parent decides when the run ends); it exits
on ``stop`` (answering with its statistics, `report`) or when the parent's end of the pipe
closes, so a killed run leaves no rig behind.

Transport: the images go through a ring of `RING_SLOTS` frames in shared memory (a memfd both
processes map), the messages over a socketpair wrapped in multiprocessing.connection.Connection
are small pickled tuples, as drake_swing.hardware.ur_client_process's. (Sending the 1.5 MB of a
paper-resolution frame over the socket blocked the child until the parent's reader thread had
taken it in ~200 kB pieces, each waiting for the GIL that the control loop holds: the rig fell
to 0.6 of real time.) Each slot starts with the seq of the frame written into it, written after
its images; the parent copies a slot and then reads its seq again: a slot overwritten while it
was copied (the loop more than RING_SLOTS frames behind) is a lost frame, counted as dropped.
"""

import mmap
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from dataclasses import dataclass, replace
from multiprocessing.connection import Connection

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, EventStatus, LeafSystem, State

from drake_swing.hardware.child_process import how_it_ended, start_module
from drake_swing.hardware.ur_client_process import set_realtime_priority
from drake_swing.scenario import Scenario
from drake_swing.systems.camera_source import CameraFrame
from drake_swing.systems.context_value import ContextValue, write_if_changed
from drake_swing.systems.estimator import BACKGROUND_PRIORITY_BELOW

READY_TIMEOUT_S = 120.0  # building the world and its first render (VTK: a few seconds)
STOP_TIMEOUT_S = 2.0
RIG_MAX_PRIORITY = 69  # below the control loop's SCHED_FIFO 70 (apps.run.CONTROL_RT_PRIORITY)
# `--camera sim`: above the filter step's worker, which runs BACKGROUND_PRIORITY_BELOW under the
# control loop (65), so that the cameras, hardware in a live run, are not held up by the step
# that waits for them (README "Live run").
RIG_DEFAULT_PRIORITY = RIG_MAX_PRIORITY + 2 - BACKGROUND_PRIORITY_BELOW
RING_SLOTS = 16  # frames in shared memory: 0.45 s at 35 Hz
# The child looks for the parent's stop every 10 plant steps (its poll costs as much as a step).
STOP_POLL_STEPS = 10
_SEQ = struct.Struct("<q")  # a slot's header: the seq of the frame in it, -1 while written


class CameraRigError(RuntimeError):
    """The simulated camera rig could not start or stopped; the message names the cause."""


@dataclass(frozen=True)
class RigFrame:
    """One frame as the child announces it: the CameraSource's, stamped in CLOCK_MONOTONIC;
    its images are in ring slot seq % RING_SLOTS, `present[i]` False for a dropped image."""

    seq: int
    stamp: float  # time.monotonic() of the acquisition
    present: tuple[bool, ...]


class _Ring:
    """RING_SLOTS frames of the scenario's cameras' grey images in a shared mapping."""

    def __init__(self, fd: int, shapes: list[tuple[int, int]], create: bool = False) -> None:
        self.shapes = shapes
        self._offsets = np.cumsum([_SEQ.size] + [h * w for h, w in shapes])
        self.slot_bytes = int(self._offsets[-1])
        if create:
            os.ftruncate(fd, RING_SLOTS * self.slot_bytes)
        self.memory = mmap.mmap(fd, RING_SLOTS * self.slot_bytes)
        if create:
            for k in range(RING_SLOTS):
                _SEQ.pack_into(self.memory, k * self.slot_bytes, -1)

    def _base(self, seq: int) -> int:
        return (seq % RING_SLOTS) * self.slot_bytes

    def _image(self, base: int, i: int) -> np.ndarray:
        h, w = self.shapes[i]
        return np.frombuffer(self.memory, np.uint8, h * w, base + int(self._offsets[i])
                             ).reshape(h, w)

    def write(self, seq: int, images: tuple[np.ndarray | None, ...]) -> None:
        base = self._base(seq)
        _SEQ.pack_into(self.memory, base, -1)
        for i, image in enumerate(images):
            if image is not None:
                self._image(base, i)[:] = image
        _SEQ.pack_into(self.memory, base, seq)

    def read(self, frame: RigFrame) -> tuple[np.ndarray | None, ...] | None:
        """Copies of the frame's images, or None if its slot was overwritten meanwhile."""
        base = self._base(frame.seq)
        if _SEQ.unpack_from(self.memory, base)[0] != frame.seq:
            return None
        images = tuple(self._image(base, i).copy() if present else None
                       for i, present in enumerate(frame.present))
        if _SEQ.unpack_from(self.memory, base)[0] != frame.seq:
            return None
        return images

    def close(self) -> None:
        try:
            self.memory.close()
        except BufferError:
            pass  # an image view still alive: the mapping goes with the process


def _shapes(scenario: Scenario) -> list[tuple[int, int]]:
    return [(c.height, c.width) for c in scenario.cameras]


# ---------------------------------------------------------------------------- the child


def _child_main(fd: int, ring_fd: int, rt_priority: int) -> None:
    os.dup2(2, 1)
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)  # the parent decides (module docstring)
    conn = Connection(fd)
    try:
        scenario = conn.recv()
        ring = _Ring(ring_fd, _shapes(scenario))
        world = _ChildWorld(scenario)
        conn.send(("ready", _scheduling(rt_priority)))
        if conn.recv()[0] != "go":
            os._exit(0)
        conn.send(("bye", world.run(conn, ring)))
    except (EOFError, BrokenPipeError, ConnectionError):
        pass  # the parent is gone: nothing to tell
    except Exception as e:  # reported to the parent, which stops the robot (an OSError too)
        try:
            conn.send(("error", f"{type(e).__name__}: {e}"))
        except OSError:
            pass
    os._exit(0)  # no Drake or VTK destructors: nothing of this process needs them


def _scheduling(rt_priority: int) -> str:
    """SCHED_FIFO `rt_priority`, or normal scheduling for 0 (module docstring). Measured at
    the paper's resolution on two cores (README "Live run"): at normal scheduling the rig
    starves once the run's filter step works in the background at SCHED_FIFO 65 (its frames up
    to 0.4 s late, the estimate stale); just above that step it kept time in 6 of 6 runs. (In
    session 15, with a costlier rig, one at 60 over a step at normal scheduling, catching up,
    held a core for up to a second.)"""
    if rt_priority > 0:
        return set_realtime_priority(rt_priority, all_threads=True)
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    return "normal scheduling"


class _ChildWorld:
    """The open-loop world, initialised and rendered once, ready to run (module docstring)."""

    def __init__(self, scenario: Scenario) -> None:
        from pydrake.systems.analysis import Simulator

        from drake_swing.stations.simulated_world import build_world

        world = build_world(scenario, hold_home=True)
        self._simulator = Simulator(world.diagram)
        context = self._simulator.get_mutable_context()
        world.set_initial_conditions(context, scenario)
        self._tick = scenario.simulation.time_step_s
        self._frame_port = world.diagram.GetOutputPort("camera_frame")
        self._world_context = world.diagram.GetMyContextFromRoot(context)
        cv2.setNumThreads(1)  # module docstring
        self._simulator.Initialize()
        # The first step acquires frame 0 (the first render, the noise bank: ~80 ms), before
        # t = 0 is tied to the wall clock, so the first frames are not late.
        self._simulator.AdvanceTo(self._tick)

    def run(self, conn: Connection, ring: _Ring) -> dict:
        """Runs in real time from now until the parent says stop; returns `report`."""
        start, cpu = time.monotonic(), time.process_time()
        t, last, sent, lags, steps = self._tick, -1, 0, [], 1
        while steps % STOP_POLL_STEPS or not conn.poll():
            steps += 1
            t = steps * self._tick
            self._simulator.AdvanceTo(t)
            frame: CameraFrame | None = self._frame_port.Eval(self._world_context)
            if frame is None or frame.seq == last:
                continue
            last = frame.seq
            due = start + frame.t_delivered
            if conn.poll(max(due - time.monotonic(), 0.0)):
                break  # the stop came while the frame waited for its delivery time
            ring.write(frame.seq, frame.images)
            lags.append(time.monotonic() - due)
            conn.send(("frame", RigFrame(frame.seq, start + frame.t_acquired,
                                         tuple(image is not None for image in frame.images))))
            sent += 1
        conn.recv()  # "stop" (or EOFError: the parent is gone)
        wall = time.monotonic() - start
        return {"sim_time_s": t, "wall_time_s": wall, "realtime_factor": t / max(wall, 1e-9),
                "cpu_s": time.process_time() - cpu, "frames_sent": sent,
                "send_lag_mean_ms": 1e3 * float(np.mean(lags)) if lags else float("nan"),
                "send_lag_max_ms": 1e3 * float(np.max(lags)) if lags else float("nan")}


# ---------------------------------------------------------------------------- the parent


@dataclass(frozen=True)
class _RigState(ContextValue):
    offset: float | None = None  # t_sim - t_monotonic, fixed at the first poll
    latest: CameraFrame | None = None
    captured: int = 0
    delivered: int = 0
    dropped: int = 0


class SimulatedCameraRig(LeafSystem):
    """The simulated world's cameras in a child process, delivered as a live camera's
    (module docstring).

    .. pydrake_system::

        name: SimulatedCameraRig
        output_ports:
        - frame
        - stats

    ``frame`` is the latest delivered CameraFrame (None before the first); ``stats`` (3) =
    [frames acquired by the rig, frames delivered, images dropped], as every camera source's.
    The child starts at `start()` (or at the first poll, which then waits for it) and ends at
    `close()`, whose statistics are `report`.
    """

    def __init__(self, scenario: Scenario, tick_s: float, rt_priority: int = 0) -> None:
        super().__init__()
        self._scenario = scenario
        self._rt_priority = rt_priority
        self._names = tuple(c.name for c in scenario.cameras)
        self._process: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._ring: _Ring | None = None
        self._poller = None  # a select.poll on the connection, once started
        self._failure: str | None = None
        self._went: float | None = None  # CLOCK_MONOTONIC when the child was told to go
        self.scheduling = ""  # how the child runs, once started
        self.report: dict | None = None
        self._state = self.DeclareAbstractState(AbstractValue.Make(_RigState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(tick_s, 0.0, self._poll)
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("frame", lambda: AbstractValue.Make(None),
                                       self._calc_frame, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("stats", 3, self._calc_stats, prerequisites_of_calc=deps)

    @property
    def rt_priority(self) -> int:
        """The child's SCHED_FIFO priority (0: normal scheduling), as asked for."""
        return self._rt_priority

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    def start(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Starts the child and waits until its world is built and rendered once."""
        if self._process is not None:
            return
        ring_fd = os.memfd_create("drake-swing camera rig")
        parent_sock, child_sock = socket.socketpair()
        try:
            self._ring = _Ring(ring_fd, _shapes(self._scenario), create=True)
            fds = (child_sock.fileno(), ring_fd)
            self._process = start_module("drake_swing.stations.camera_rig",
                                         [*map(str, fds), str(self._rt_priority)], fds)
        except BaseException:
            parent_sock.close()
            if self._ring is not None:
                self._ring.close()
                self._ring = None
            raise
        finally:
            child_sock.close()
            os.close(ring_fd)  # each process keeps its mapping
        self._conn = Connection(parent_sock.detach())
        self._poller = select.poll()
        self._poller.register(self._conn.fileno(), select.POLLIN)
        try:
            self._conn.send(self._scenario)
            if not self._conn.poll(timeout_s):
                raise CameraRigError(f"the simulated camera rig was not ready within "
                                     f"{timeout_s:.0f} s")
            kind, value = self._conn.recv()
        except (EOFError, OSError) as e:
            how = self._exit()
            self.close()
            raise CameraRigError(f"the simulated camera rig died while starting ({how})") from e
        except CameraRigError:
            self.close()
            raise
        if kind != "ready":
            self.close()
            raise CameraRigError(f"the simulated camera rig failed to start: {value}")
        self.scheduling = value

    def _exit(self) -> str:
        return "not started" if self._process is None else how_it_ended(self._process, 1.0)

    def _readable(self, conn: Connection, timeout_s: float) -> bool:
        # A poll at every tick: select.poll registered once costs 1.5 us, Connection.poll 8.
        if timeout_s > 0.0 or self._poller is None:
            return conn.poll(timeout_s)
        return bool(self._poller.poll(0))

    def _receive(self, timeout_s: float = 0.0) -> list[RigFrame]:
        """The frames the child announced since the last call; notes a bye or a failure."""
        frames: list[RigFrame] = []
        conn = self._conn
        while conn is not None and self._failure is None and self._readable(conn, timeout_s):
            try:
                kind, value = conn.recv()
            except (EOFError, OSError) as e:
                self._failure = (f"the simulated camera rig stopped ({type(e).__name__}, "
                                 f"{self._exit()})")
                break
            if kind == "frame":
                frames.append(value)
            elif kind == "bye":
                self.report = value
                self._failure = "the simulated camera rig has stopped"
            else:  # "error"
                self._failure = f"the simulated camera rig failed: {value}"
        return frames

    def close(self) -> dict | None:
        """Stops the child (its statistics become `report`); kills it if it does not answer."""
        process, conn, ring = self._process, self._conn, self._ring
        if process is None:
            return self.report
        if conn is not None:
            try:
                conn.send(("stop", None))
                deadline = time.monotonic() + STOP_TIMEOUT_S
                while self._failure is None and time.monotonic() < deadline:
                    self._receive(timeout_s=max(deadline - time.monotonic(), 0.0))
            except OSError:
                pass
        self._process = self._conn = self._ring = self._poller = None
        try:
            process.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5.0)
        if conn is not None:
            conn.close()
        if ring is not None:
            ring.close()
        return self.report

    def _go(self) -> float:
        """Starts the child's clock (once: a second Context's first poll shares it); returns
        a CLOCK_MONOTONIC instant no later than its t = 0."""
        self.start()
        assert self._conn is not None
        if self._went is None:
            self._went = time.monotonic()
            try:
                self._conn.send(("go", None))
            except OSError as e:
                raise CameraRigError(f"the simulated camera rig stopped before it started "
                                     f"({type(e).__name__}, {self._exit()})") from e
        return self._went

    def _poll(self, context: Context, state: State) -> EventStatus:
        s: _RigState = context.get_abstract_state(self._state).get_value()
        before, t = s, context.get_time()
        if s.offset is None:
            s = replace(s, offset=t - self._go())
        if self._ring is None:
            raise CameraRigError("the simulated camera rig is closed")
        frames = self._receive()
        if not frames and self._failure is not None:
            raise CameraRigError(self._failure)
        if frames:
            # Only the newest reaches the estimator: the others' images count as dropped.
            newest = frames[-1]
            images = self._ring.read(newest)
            lost = sum(len(f.present) for f in frames[:-1])
            if images is None:  # overwritten while copied: the loop is RING_SLOTS behind
                s = replace(s, captured=newest.seq + 1, dropped=s.dropped + lost + len(
                    newest.present))
            else:
                frame = CameraFrame(newest.seq, min(newest.stamp + s.offset, t), t,
                                    self._names, tuple(_read_only(i) for i in images))
                s = replace(s, latest=frame, captured=newest.seq + 1,
                            delivered=s.delivered + 1, dropped=s.dropped + lost + sum(
                                image is None for image in images))
        return write_if_changed(state, self._state, before, s)  # no frame: unchanged

    def _calc_frame(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().latest)

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        s = context.get_abstract_state(self._state).get_value()
        output.SetFromVector([s.captured, s.delivered, s.dropped])


def _read_only(image: np.ndarray | None) -> np.ndarray | None:
    if image is not None:
        image.flags.writeable = False
    return image


if __name__ == "__main__":
    # Through the package, so that pickled RigFrame names its module, not __main__.
    from drake_swing.stations.camera_rig import _child_main as child_main

    child_main(int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
