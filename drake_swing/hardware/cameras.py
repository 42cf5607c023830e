"""Real and recorded cameras with the ports of drake_swing.systems.camera_source.CameraSource.

Every source here has the output ports ``frame`` (the latest delivered `CameraFrame`, None
before the first) and ``stats`` (3) = [frames captured, frames delivered, images dropped], so
the estimator cannot tell them from the simulated source.

`OpenCvCameraSource` grabs from one cv2.VideoCapture per camera (a device index, a video file
or a GStreamer pipeline), each in its own thread, converts to grey and stamps each image when
its grab returns (time.monotonic(), minus an optional known `latency_offset_s`). The Simulator
clock mapping: at the source's first poll it takes the offset
``t_sim = t_monotonic + (t0_sim - t0_monotonic)``; with realtime rate 1 the Simulator keeps sim
time on that line (call Simulator.ResetStatistics() right before the first AdvanceTo, or a slow
Initialize is caught up at full speed afterwards). A stamp is clamped to the polling time, so
t_acquired <= t_delivered even when the simulator lags. Images of the cameras are grouped into
one frame when their stamps are within `max_skew_s`; a camera that has nothing that close after
`max_skew_s` of waiting is delivered as a dropped image (None). A file is read at its own frame
rate, as a live camera would deliver it. captured counts grabs of the busiest camera.

`FrameRecorder` writes a run to a directory: ``frames/<seq>_<camera>.png`` (lossless grey),
``robot_states.npz`` (t, q_measured at the robot rate), ``frames.jsonl`` (one frame object a
line, appended once its images are saved) and ``manifest.json``::

    {"format": "drake-swing recording", "version": 1, "camera_names": [...],
     "image_sizes": [[w, h] | null, ...], "robot_states": "robot_states.npz",
     "frames_index": "frames.jsonl", "complete": true,
     "frames": [{"seq", "t_acquired", "t_delivered", "images": [path | null, ...],
                 "q_measured": [6 floats]}, ...]}

The manifest is first written at the first frame with ``"complete": false`` and no frames;
a recording cut short (crash, SIGKILL, power) is read from frames.jsonl, up to its last whole
line. Frames must have increasing seq and increasing acquisition and delivery times.

`ReplayCameraSource` delivers such a recording: each frame at its recorded t_delivered (to the
polling tick), with its recorded seq and times, so replaying is deterministic; a directory or
manifest that does not fit raises `RecordingError` saying what to fix.

The capture threads, the recorder's writer thread and its rows are resources held on the
systems (like a file handle), created lazily and ended by `close()`; everything a downstream
system sees is in the Context.
"""

import json
import math
import os
import queue
import re
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    EventStatus,
    LeafSystem,
    State,
)

from drake_swing.systems.camera_source import CameraFrame
from drake_swing.systems.context_value import ContextValue, write_if_changed

RECORDING_FORMAT = "drake-swing recording"
RECORDING_VERSION = 1
MANIFEST = "manifest.json"
FRAMES_INDEX = "frames.jsonl"  # one frame per line, appended as the frames are saved
ROBOT_STATES = "robot_states.npz"


class CameraSpecError(ValueError):
    """A camera spec cannot be used; the message names the spec."""


class RecordingError(ValueError):
    """A recording directory or its manifest is malformed; the message says what to fix."""


def _abstract(value: object) -> AbstractValue:
    return AbstractValue.Make(value)


def _read_only(image: np.ndarray) -> np.ndarray:
    image.flags.writeable = False
    return image


def _with_captured(s: ContextValue, captured: int) -> ContextValue:
    """A camera poll's state with its `captured` count (itself when the count is the same)."""
    return s if captured == s.captured else replace(s, captured=captured)


def grey(image: np.ndarray) -> np.ndarray:
    """uint8 grey H x W of an OpenCV image (BGR, BGRA or already grey)."""
    if image.ndim == 2:
        return np.ascontiguousarray(image)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


# ---------------------------------------------------------------------------- OpenCV capture


@dataclass(frozen=True)
class CaptureSpec:
    kind: str  # device | file | gstreamer
    value: int | str
    text: str


def parse_capture_spec(text: str) -> CaptureSpec:
    """A device index ("0"), a GStreamer pipeline (has "!"), or an existing video file."""
    s = text.strip()
    if not s:
        raise CameraSpecError("empty OpenCV camera spec: give a device index, a video file or "
                              "a GStreamer pipeline")
    if s.isdigit():
        return CaptureSpec("device", int(s), text)
    if "!" in s:
        return CaptureSpec("gstreamer", s, text)
    if not Path(s).is_file():
        raise CameraSpecError(f"OpenCV camera spec {text!r}: no such video file (nor a device "
                              f"index or a GStreamer pipeline with '!')")
    return CaptureSpec("file", s, text)


def split_capture_specs(text: str) -> list[str]:
    """SPEC[,SPEC]; pipelines whose caps contain commas are separated with ';' instead."""
    separator = ";" if ";" in text else ","
    return [part for part in text.split(separator) if part.strip()] or [text]


def open_capture(spec: CaptureSpec, label: str) -> cv2.VideoCapture:
    if spec.kind == "gstreamer":
        if not re.search(r"GStreamer:\s*YES", cv2.getBuildInformation()):
            raise CameraSpecError(f"{label}: GStreamer pipeline {spec.text!r} needs an OpenCV "
                                  f"built with GStreamer; this one ({cv2.__version__}) is not")
        capture = cv2.VideoCapture(spec.value, cv2.CAP_GSTREAMER)
    else:
        capture = cv2.VideoCapture(spec.value)
    if not capture.isOpened():
        capture.release()
        raise CameraSpecError(f"{label}: cannot open {spec.kind} {spec.text!r} with OpenCV")
    return capture


@dataclass(frozen=True)
class _Grab:
    count: int
    stamp: float  # time.monotonic()
    image: np.ndarray


class _Grabber:
    """One capture in its own thread; `latest` is the newest grey image and its stamp."""

    def __init__(self, capture: cv2.VideoCapture, spec: CaptureSpec, latency_offset_s: float
                 ) -> None:
        self._capture = capture
        self._latency = latency_offset_s
        fps = capture.get(cv2.CAP_PROP_FPS) if spec.kind == "file" else 0.0
        self._pace = 1.0 / fps if fps and math.isfinite(fps) and fps > 0 else (
            1.0 / 30.0 if spec.kind == "file" else 0.0)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._latest: _Grab | None = None
        self.ended = False
        self._thread = threading.Thread(target=self._run, name=f"camera {spec.text}",
                                        daemon=True)

    def start(self) -> None:
        if not self._thread.is_alive() and not self._stop.is_set():
            self._thread.start()

    def _run(self) -> None:
        count = 0
        next_time = time.monotonic()
        try:
            while not self._stop.is_set():
                if self._pace:
                    next_time += self._pace
                    delay = next_time - time.monotonic()
                    if delay > 0 and self._stop.wait(delay):
                        break
                ok, image = self._capture.read()
                stamp = time.monotonic() - self._latency
                if not ok or image is None:
                    break
                count += 1
                with self._lock:
                    self._latest = _Grab(count, stamp, _read_only(grey(image)))
        finally:
            self.ended = True
            self._capture.release()

    @property
    def latest(self) -> _Grab | None:
        with self._lock:
            return self._latest

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        elif not self.ended:
            self._capture.release()


@dataclass(frozen=True)
class _LiveState(ContextValue):
    offset: float | None = None  # t_sim - t_monotonic, fixed at the first poll
    seen: tuple[int, ...] = ()  # grab count consumed per camera
    latest: CameraFrame | None = None
    captured: int = 0
    delivered: int = 0
    dropped: int = 0



class OpenCvCameraSource(LeafSystem):
    """Live cameras through OpenCV (module docstring).

    .. pydrake_system::

        name: OpenCvCameraSource
        output_ports:
        - frame
        - stats

    One spec per camera name, in order. The captures are opened here (a spec that cannot be
    opened raises CameraSpecError naming it) and start grabbing at the first poll.
    """

    def __init__(self, specs: list[str], camera_names: list[str], tick_s: float,
                 image_sizes: list[tuple[int, int]] | None = None, max_skew_s: float = 0.01,
                 latency_offset_s: float = 0.0) -> None:
        super().__init__()
        if len(specs) != len(camera_names):
            raise CameraSpecError(f"opencv:{','.join(specs)} gives {len(specs)} camera(s) but "
                                  f"the scenario has {len(camera_names)}: "
                                  f"{', '.join(camera_names)}")
        self._names = tuple(camera_names)
        self._sizes = image_sizes
        self._skew = max_skew_s
        self._labels = [f"camera {i} ({name}, spec {spec!r})"
                        for i, (name, spec) in enumerate(zip(camera_names, specs, strict=True))]
        self._grabbers: list[_Grabber] = []
        try:
            for spec_text, label in zip(specs, self._labels, strict=True):
                try:
                    spec = parse_capture_spec(spec_text)
                except CameraSpecError as e:
                    raise CameraSpecError(f"{label}: {e}") from e
                self._grabbers.append(_Grabber(open_capture(spec, label), spec,
                                               latency_offset_s))
        except CameraSpecError:
            self.close()
            raise
        self._state = self.DeclareAbstractState(_abstract(
            _LiveState(seen=(0,) * len(self._names))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(tick_s, 0.0, self._poll)
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("frame", lambda: _abstract(None), self._calc_frame,
                                       prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("stats", 3, self._calc_stats, prerequisites_of_calc=deps)

    def close(self) -> None:
        for grabber in self._grabbers:
            grabber.close()

    @property
    def ended(self) -> bool:
        """Every capture has stopped (end of file, unplugged camera)."""
        return all(g.ended for g in self._grabbers)

    def _check_size(self, i: int, image: np.ndarray) -> None:
        if self._sizes is None:
            return
        w, h = self._sizes[i]
        if image.shape != (h, w):
            raise CameraSpecError(
                f"{self._labels[i]} delivers {image.shape[1]}x{image.shape[0]} images but the "
                f"scenario's calibration of {self._names[i]} is {w}x{h}")

    def _poll(self, context: Context, state: State) -> EventStatus:
        s: _LiveState = context.get_abstract_state(self._state).get_value()
        before, t = s, context.get_time()
        now = time.monotonic()
        if s.offset is None:
            for grabber in self._grabbers:
                grabber.start()
            s = replace(s, offset=t - now)
        grabs = [g.latest for g in self._grabbers]
        fresh = [i for i, g in enumerate(grabs) if g is not None and g.count > s.seen[i]]
        captured = max((g.count for g in grabs if g is not None), default=0)
        if fresh:
            stamps = [grabs[i].stamp for i in fresh]
            newest = max(stamps)
            complete = len(fresh) == len(grabs) and newest - min(stamps) <= self._skew
            if complete or now - min(stamps) > self._skew:
                images: list[np.ndarray | None] = [None] * len(grabs)
                used = []
                for i in fresh:
                    if newest - grabs[i].stamp <= self._skew:
                        self._check_size(i, grabs[i].image)
                        images[i] = grabs[i].image
                        used.append(grabs[i].stamp)
                seen = tuple(grabs[i].count if i in fresh else c for i, c in enumerate(s.seen))
                t_acquired = min(float(np.mean(used)) + s.offset, t)
                frame = CameraFrame(s.delivered, t_acquired, t, self._names, tuple(images))
                s = replace(s, seen=seen, latest=frame, delivered=s.delivered + 1,
                            dropped=s.dropped + sum(image is None for image in images))
        return write_if_changed(state, self._state, before, _with_captured(s, captured))

    def _calc_frame(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().latest)

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        s = context.get_abstract_state(self._state).get_value()
        output.SetFromVector([s.captured, s.delivered, s.dropped])


# ---------------------------------------------------------------------------- recording


class FrameRecorder(LeafSystem):
    """Writes the frames, their times and the robot states of a run (module docstring).

    .. pydrake_system::

        name: FrameRecorder
        input_ports:
        - camera_frame
        - q_measured

    Frames are looked for every `frame_poll_s` (the camera source's tick, so none is missed)
    and written by a background thread; q_measured is logged every `robot_period_s`.
    Replayable up to a crash: at the first frame manifest.json is written with
    ``"complete": false`` and ``"frames_index": "frames.jsonl"``, and the writer appends a
    frame's line to frames.jsonl (flushed) only after its images are on disk. `close()` waits
    for the writer and writes robot_states.npz and the complete manifest (frames inline). The
    rows and the writer live on the recorder: use one recorder per run.
    """

    def __init__(self, directory: Path, camera_names: list[str], frame_poll_s: float,
                 robot_period_s: float) -> None:
        super().__init__()
        self.directory = Path(directory)
        self._names = tuple(camera_names)
        self.DeclareAbstractInputPort("camera_frame", _abstract(None))
        self.DeclareVectorInputPort("q_measured", 6)
        self.DeclarePeriodicPublishEvent(frame_poll_s, 0.0, self._record_frame)
        self.DeclarePeriodicPublishEvent(robot_period_s, 0.0, self._record_robot)
        self._frames: list[dict] = []
        self._sizes: list[list[int] | None] = [None] * len(self._names)
        self._robot_t: list[float] = []
        self._robot_q: list[np.ndarray] = []
        self._last_seq: int | None = None
        self._queue: queue.Queue[tuple[dict, list[tuple[Path, np.ndarray]]] | None] = \
            queue.Queue()
        self._writer: threading.Thread | None = None
        self._error: Exception | None = None
        self._closed = False

    def _manifest(self, complete: bool) -> dict:
        manifest = {"format": RECORDING_FORMAT, "version": RECORDING_VERSION,
                    "camera_names": list(self._names), "image_sizes": self._sizes,
                    "robot_states": ROBOT_STATES, "frames_index": FRAMES_INDEX,
                    "complete": complete}
        manifest["frames"] = self._frames if complete else []
        return manifest

    def _start(self) -> None:
        (self.directory / "frames").mkdir(parents=True, exist_ok=True)
        _replace_json(self.directory / MANIFEST, self._manifest(complete=False))
        self._writer = threading.Thread(target=self._write, name="frame-recorder",
                                        daemon=True)
        self._writer.start()

    def _write(self) -> None:
        # Compressing PNGs is no control-loop work: back to normal scheduling if the run
        # gave its threads real-time priority (drake_swing.apps.run).
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        with open(self.directory / FRAMES_INDEX, "a") as index:
            while (item := self._queue.get()) is not None:
                row, images = item
                try:
                    for path, image in images:
                        if not cv2.imwrite(str(path), image):
                            raise OSError(f"cv2.imwrite failed for {path}")
                    index.write(json.dumps(row) + "\n")
                    index.flush()
                except Exception as e:  # reported by close()
                    self._error = self._error or e

    def _record_frame(self, context: Context) -> None:
        frame: CameraFrame | None = self.get_input_port(0).Eval(context)
        if frame is None or frame.seq == self._last_seq or self._closed:
            return
        self._last_seq = frame.seq
        paths: list[str | None] = []
        images: list[tuple[Path, np.ndarray]] = []
        for i, (name, image) in enumerate(zip(self._names, frame.images, strict=True)):
            if image is None:
                paths.append(None)
                continue
            relative = f"frames/{frame.seq:06d}_{name}.png"
            images.append((self.directory / relative, image))
            self._sizes[i] = [int(image.shape[1]), int(image.shape[0])]
            paths.append(relative)
        q = self.get_input_port(1).Eval(context) if self.get_input_port(1).HasValue(context) \
            else np.full(6, np.nan)
        row = {"seq": int(frame.seq), "t_acquired": float(frame.t_acquired),
               "t_delivered": float(frame.t_delivered), "images": paths,
               "q_measured": [float(v) for v in q]}
        self._frames.append(row)
        if self._writer is None:
            self._start()  # after the sizes of the first frame are known
        self._queue.put((row, images))

    def _record_robot(self, context: Context) -> None:
        if self.get_input_port(1).HasValue(context):
            self._robot_t.append(context.get_time())
            self._robot_q.append(np.array(self.get_input_port(1).Eval(context)))

    def close(self) -> Path:
        """Finishes the images and writes the complete manifest; returns the manifest's path."""
        path = self.directory / MANIFEST
        if self._closed:
            return path
        self._closed = True
        if self._writer is not None:
            self._queue.put(None)
            self._writer.join()
        if self._error is not None:
            raise RecordingError(f"writing the recording in {self.directory}: {self._error}")
        self.directory.mkdir(parents=True, exist_ok=True)
        np.savez(self.directory / ROBOT_STATES, t=np.array(self._robot_t),
                 q=np.array(self._robot_q).reshape(-1, 6))
        _replace_json(path, self._manifest(complete=True))
        return path


def _replace_json(path: Path, document: dict) -> None:
    """Writes through a temporary file and a rename, so a crash never leaves half a file."""
    temporary = path.with_name(f".{path.name}.partial")
    temporary.write_text(json.dumps(document, indent=1))
    os.replace(temporary, path)


# ---------------------------------------------------------------------------- replay


@dataclass(frozen=True)
class RecordedFrame:
    seq: int
    t_acquired: float
    t_delivered: float
    images: tuple[Path | None, ...]


def _number(value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise RecordingError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def load_recording(directory: Path, camera_names: list[str],
                   image_sizes: list[tuple[int, int]] | None = None) -> list[RecordedFrame]:
    """The frames of a FrameRecorder directory, validated (RecordingError says what to fix)."""
    directory = Path(directory)
    if not directory.is_dir():
        raise RecordingError(f"replay directory {directory} does not exist")
    path = directory / MANIFEST
    if not path.is_file():
        raise RecordingError(f"{directory} has no {MANIFEST}: replay a directory written by "
                             f"FrameRecorder (drake-swing run --record --output DIR)")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RecordingError(f"{path} is not valid JSON: {e}") from e
    if not isinstance(manifest, dict) or manifest.get("format") != RECORDING_FORMAT:
        raise RecordingError(f"{path}: 'format' must be {RECORDING_FORMAT!r}; is this a "
                             f"FrameRecorder manifest?")
    if manifest.get("version") != RECORDING_VERSION:
        raise RecordingError(f"{path}: version {manifest.get('version')!r} is not supported "
                             f"(this reader knows version {RECORDING_VERSION})")
    names = manifest.get("camera_names")
    if names != list(camera_names):
        raise RecordingError(f"{path}: camera_names {names!r} differ from the scenario's "
                             f"cameras {list(camera_names)!r}: replay with the scenario the "
                             f"recording was made with")
    sizes = manifest.get("image_sizes")
    if not (isinstance(sizes, list) and len(sizes) == len(names) and all(
            size is None or (isinstance(size, list) and len(size) == 2 and all(
                isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in size))
            for size in sizes)):
        raise RecordingError(f"{path}: 'image_sizes' must list [width, height] (positive "
                             f"integers) or null for each of the {len(names)} cameras, got "
                             f"{sizes!r}: re-record, or fix it from the PNG sizes")
    if image_sizes is not None:
        for name, recorded, expected in zip(names, sizes, image_sizes, strict=True):
            if recorded is not None and list(recorded) != list(expected):
                raise RecordingError(f"{path}: {name} was recorded at {recorded[0]}x"
                                     f"{recorded[1]} but the scenario's calibration is "
                                     f"{expected[0]}x{expected[1]}")
    rows = manifest.get("frames")
    if manifest.get("complete") is False and isinstance(manifest.get("frames_index"), str):
        rows = _read_index(directory, manifest["frames_index"])  # cut short: the index
    if not isinstance(rows, list):
        raise RecordingError(f"{path}: 'frames' must be a list of frames")
    frames: list[RecordedFrame] = []
    last_delivered = last_acquired = -math.inf
    last_seq: int | None = None
    for k, row in enumerate(rows):
        where = f"{path}: frames[{k}]"
        if not isinstance(row, dict):
            raise RecordingError(f"{where} must be an object")
        missing = [key for key in ("seq", "t_acquired", "t_delivered", "images") if key not in row]
        if missing:
            raise RecordingError(f"{where} lacks {', '.join(missing)}")
        t_acquired = _number(row["t_acquired"], f"{where}.t_acquired")
        t_delivered = _number(row["t_delivered"], f"{where}.t_delivered")
        if t_delivered < t_acquired:
            raise RecordingError(f"{where}: t_delivered {t_delivered} is before t_acquired "
                                 f"{t_acquired}")
        if t_delivered < last_delivered:
            raise RecordingError(f"{where}: t_delivered {t_delivered} is before the previous "
                                 f"frame's {last_delivered}; frames must be in delivery order")
        last_delivered = t_delivered
        if not t_acquired > last_acquired:
            raise RecordingError(f"{where}: t_acquired {t_acquired} is not after the previous "
                                 f"frame's {last_acquired}; acquisition stamps must increase "
                                 f"(remove or re-stamp the frame)")
        last_acquired = t_acquired
        images = row["images"]
        if not isinstance(images, list) or len(images) != len(names):
            raise RecordingError(f"{where}.images must list one file (or null) per camera "
                                 f"({len(names)})")
        files: list[Path | None] = []
        for i, name in enumerate(images):
            if name is None:
                files.append(None)
                continue
            file = (directory / str(name)).resolve()
            if directory.resolve() not in file.parents:
                raise RecordingError(f"{where}.images[{i}] = {name!r} points outside {directory}")
            if not file.is_file():
                raise RecordingError(f"{where}.images[{i}]: file {name} is missing")
            files.append(file)
        if isinstance(row["seq"], bool) or not isinstance(row["seq"], int):
            raise RecordingError(f"{where}.seq must be an integer")
        if last_seq is not None and row["seq"] <= last_seq:
            raise RecordingError(f"{where}.seq {row['seq']} is not after the previous frame's "
                                 f"{last_seq}: each frame needs a new, increasing seq (the "
                                 f"estimator skips repeated ones)")
        last_seq = row["seq"]
        frames.append(RecordedFrame(row["seq"], t_acquired, t_delivered, tuple(files)))
    return frames


def _read_index(directory: Path, name: str) -> list:
    """The frames of an index file; a last line cut short by a crash is left out."""
    index = directory / name
    if not index.is_file():
        return []  # the run ended before its first frame was saved
    try:
        lines = index.read_text().split("\n")
    except UnicodeDecodeError as e:
        raise RecordingError(f"{index} is not UTF-8 text ({e}): re-record") from e
    rows = []
    for k, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError as e:
            if k == len(lines) - 1:  # no newline after it: the write was cut short
                break
            raise RecordingError(f"{index}: line {k + 1} is not valid JSON ({e}): remove "
                                 f"that line") from e
    return rows


@dataclass(frozen=True)
class _ReplayState(ContextValue):
    next_index: int = 0  # first frame not delivered yet
    latest: CameraFrame | None = None
    captured: int = 0
    delivered: int = 0
    dropped: int = 0



class ReplayCameraSource(LeafSystem):
    """Delivers a FrameRecorder directory at its recorded times (module docstring).

    .. pydrake_system::

        name: ReplayCameraSource
        output_ports:
        - frame
        - stats

    Polled every `tick_s`; a frame is delivered at the first tick at or after its recorded
    t_delivered (within half a tick). Only the newest frame of a tick is loaded from disk.
    """

    def __init__(self, directory: Path, camera_names: list[str], tick_s: float,
                 image_sizes: list[tuple[int, int]] | None = None) -> None:
        super().__init__()
        self.directory = Path(directory)
        self._names = tuple(camera_names)
        self._sizes = image_sizes
        self._tick = tick_s
        self.frames = load_recording(self.directory, camera_names, image_sizes)
        self._acquired = np.sort([f.t_acquired for f in self.frames])
        self._state = self.DeclareAbstractState(_abstract(_ReplayState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(tick_s, 0.0, self._poll)
        deps = {self.abstract_state_ticket(self._state)}
        self.DeclareAbstractOutputPort("frame", lambda: _abstract(None), self._calc_frame,
                                       prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("stats", 3, self._calc_stats, prerequisites_of_calc=deps)

    def _load(self, frame: RecordedFrame) -> CameraFrame:
        images: list[np.ndarray | None] = []
        for i, file in enumerate(frame.images):
            if file is None:
                images.append(None)
                continue
            image = cv2.imread(str(file), cv2.IMREAD_GRAYSCALE)
            if image is None:
                raise RecordingError(f"{file} is not a readable image: re-record it or remove "
                                     f"frame seq {frame.seq} from {self.directory / MANIFEST}")
            if self._sizes is not None and image.shape != tuple(self._sizes[i][::-1]):
                raise RecordingError(f"{file} is {image.shape[1]}x{image.shape[0]} but the "
                                     f"scenario's calibration of {self._names[i]} is "
                                     f"{self._sizes[i][0]}x{self._sizes[i][1]}")
            images.append(_read_only(image))
        return CameraFrame(frame.seq, frame.t_acquired, frame.t_delivered, self._names,
                           tuple(images))

    def _poll(self, context: Context, state: State) -> EventStatus:
        s: _ReplayState = context.get_abstract_state(self._state).get_value()
        before, t = s, context.get_time() + 0.5 * self._tick
        end = s.next_index
        while end < len(self.frames) and self.frames[end].t_delivered <= t:
            end += 1
        captured = int(np.searchsorted(self._acquired, t, side="right"))
        if end > s.next_index:
            arrived = self.frames[s.next_index:end]
            s = replace(s, next_index=end, latest=self._load(arrived[-1]),
                        delivered=s.delivered + len(arrived),
                        dropped=s.dropped + sum(f.images.count(None) for f in arrived))
        return write_if_changed(state, self._state, before, _with_captured(s, captured))

    def _calc_frame(self, context: Context, output: AbstractValue) -> None:
        output.set_value(context.get_abstract_state(self._state).get_value().latest)

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        s = context.get_abstract_state(self._state).get_value()
        output.SetFromVector([s.captured, s.delivered, s.dropped])
