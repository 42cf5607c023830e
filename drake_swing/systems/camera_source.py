"""The camera source: synchronised cameras with the dynamics of visual sensing (paper section 1).

Frames are triggered together on all cameras (the paper synchronised its two cameras with PTP)
and each frame k goes through

    t_acq[k]   = t_acq[k-1] + T + e_k,              e_k ~ N(0, jitter_std^2)
    t_del[k]   = max(t_acq[k] + l_k, t_del[k-1]),  l_k ~ N(latency_mean, latency_std^2)
    image_c[k] = grey(render_c(t_acq[k])) + noise,  or dropped with probability p per camera

(the noise: rounded Gaussian draws taken from a precomputed bank at a random offset per image,
see `noise_bank`).

The max keeps delivery in acquisition order (frames share one link). Faults (`camera_faults`,
for tests and sweeps) act on the frames acquired inside their window [start_s, start_s +
duration_s): `blackout` delivers no image from the camera (as a drop), `freeze` delivers again
the camera's last image acquired before the window, with the new stamps (a hung camera driver),
and `delay` adds `delay_s` to the latency of every camera's frames (a link stall). Both normals
are truncated so that an interval is at least one trigger tick and a latency is >= 0. The source
is polled every `tick_s` (the plant's time step), so acquisition and delivery times are whole
ticks: the image is rendered from the state at exactly the time it is stamped with. Random
draws for frame k come from a generator seeded with (random_seed, k), so a run is reproducible
and the Context needs no random-number state.
"""

from dataclasses import dataclass, replace

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, EventStatus, LeafSystem, State
from pydrake.systems.sensors import ImageRgba8U

from drake_swing.systems.context_value import ContextValue, write_if_changed

_STREAM = 0xCA5E  # keeps this source's random stream apart from others fed by random_seed


@dataclass
class CameraTimingConfig:
    """The dynamics of visual sensing (paper section 1), shared by the synchronised cameras."""

    rate_hz: float = 35.0
    jitter_std_s: float = 0.002  # std of each frame interval around 1 / rate_hz
    latency_mean_s: float = 0.025  # acquisition to delivery (exposure readout + transfer)
    latency_std_s: float = 0.004
    drop_probability: float = 0.01  # per camera and frame
    noise_std: float = 2.0  # additive Gaussian image noise, grey levels (0-255)


FAULT_KINDS = ("blackout", "freeze", "delay")


@dataclass
class CameraFaultConfig:
    """A camera fault during [start_s, start_s + duration_s) (module docstring)."""

    camera: str = "all"  # a camera name, or "all"
    start_s: float = 0.0
    duration_s: float = 0.0
    kind: str = "blackout"  # blackout | freeze | delay
    delay_s: float = 0.0  # extra latency of kind "delay"

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s

    def hits(self, camera: str) -> bool:
        return self.camera in ("all", camera)


@dataclass(frozen=True)
class CameraFrame(ContextValue):
    """One synchronised acquisition: grey images (uint8, H x W, read-only) or None if dropped."""

    seq: int
    t_acquired: float
    t_delivered: float
    camera_names: tuple[str, ...]
    images: tuple[np.ndarray | None, ...]



@dataclass(frozen=True)
class _SourceState(ContextValue):
    next_acquisition: float
    next_seq: int
    in_flight: tuple[CameraFrame, ...]
    latest: CameraFrame | None
    captured: int = 0
    delivered: int = 0
    dropped_images: int = 0
    # Each camera's last image acquired outside a freeze (what a `freeze` fault repeats).
    last_images: tuple[np.ndarray | None, ...] = ()



def frame_rng(random_seed: int, seq: int) -> np.random.Generator:
    return np.random.default_rng([random_seed, _STREAM, seq])


def to_grey(rgba: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgba), cv2.COLOR_RGBA2GRAY)


NOISE_BANK_IMAGES = 4  # the noise bank holds this many images' worth of draws


def noise_bank(size: int, noise_std: float, random_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian sensor noise, rounded to grey levels, for NOISE_BANK_IMAGES images of `size`
    pixels: its positive and negative parts as uint8 (each pixel has one of them non-zero).

    Drawing 0.8 M normal deviates costs several ms per image, more than rendering it; an image
    instead takes a window of the bank at a random offset (`add_noise`). Every pixel's noise is
    still a N(0, noise_std^2) draw rounded to a grey level, independent of its neighbours; two
    images share values only where their windows overlap, shifted by the offsets' difference
    (never aligned pixel for pixel unless two offsets coincide, p = 1 / (3 size) per pair).
    """
    rng = np.random.default_rng([random_seed, _STREAM, 0x0B4A])
    n = np.clip(np.rint(noise_std * rng.standard_normal(NOISE_BANK_IMAGES * size,
                                                        np.float32)), -255, 255)
    return np.maximum(n, 0).astype(np.uint8), np.maximum(-n, 0).astype(np.uint8)


def add_noise(grey: np.ndarray, bank: tuple[np.ndarray, np.ndarray],
              rng: np.random.Generator) -> np.ndarray:
    """Additive sensor noise from `bank` (`noise_bank`) at an offset drawn from `rng` (one draw,
    so the frame's other draws do not depend on the noise), rounded to grey levels; saturates at
    0 and 255 like a sensor: clip(grey + n) = (grey (+) n+) (-) n- in saturating uint8."""
    positive, negative = bank
    offset = int(rng.integers(2**31)) % (positive.size - grey.size + 1)
    window = slice(offset, offset + grey.size)
    noisy = cv2.add(grey, positive[window].reshape(grey.shape))
    return cv2.subtract(noisy, negative[window].reshape(grey.shape), dst=noisy)


class CameraSource(LeafSystem):
    """Triggers, degrades and delivers camera frames (module docstring).

    .. pydrake_system::

        name: CameraSource
        input_ports:
        - <camera name>_rgba (one per camera)
        output_ports:
        - frame
        - stats

    ``frame`` is the latest delivered ``CameraFrame`` (None before the first). ``stats`` (3) =
    [frames captured, frames delivered, images dropped].
    """

    def __init__(self, camera_names: list[str], timing: CameraTimingConfig, tick_s: float,
                 random_seed: int, faults: list[CameraFaultConfig] | None = None) -> None:
        super().__init__()
        self._names = tuple(camera_names)
        self._timing = timing
        self._faults = tuple(faults or ())
        for fault in self._faults:
            if fault.kind not in FAULT_KINDS or (fault.camera != "all" and
                                                 fault.camera not in self._names):
                raise ValueError(f"CameraSource: fault {fault} needs kind in {FAULT_KINDS} and "
                                 f"camera 'all' or one of {', '.join(self._names)}")
        self._tick = tick_s
        self._seed = random_seed
        self._banks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for name in self._names:
            self.DeclareAbstractInputPort(f"{name}_rgba", AbstractValue.Make(ImageRgba8U()))
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(_SourceState(0.0, 0, (), None,
                                            last_images=(None,) * len(self._names)))
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(tick_s, 0.0, self._poll)
        self.DeclareAbstractOutputPort(
            "frame", lambda: AbstractValue.Make(None), self._calc_frame,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )
        self.DeclareVectorOutputPort(
            "stats", 3, self._calc_stats,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)},
        )

    def _noise_bank(self, size: int) -> tuple[np.ndarray, np.ndarray]:
        # A constant of (size, noise_std, random_seed), made once: not state.
        if size not in self._banks:
            self._banks[size] = noise_bank(size, self._timing.noise_std, self._seed)
        return self._banks[size]

    def _source_state(self, context: Context) -> _SourceState:
        return context.get_abstract_state(self._state).get_value()

    def _acquire(self, context: Context, seq: int, t: float, t_last_delivery: float,
                 last_images: tuple[np.ndarray | None, ...]
                 ) -> tuple[CameraFrame, float, int, tuple[np.ndarray | None, ...]]:
        timing = self._timing
        rng = frame_rng(self._seed, seq)
        interval = max(1.0 / timing.rate_hz + timing.jitter_std_s * rng.standard_normal(),
                       self._tick)
        latency = max(timing.latency_mean_s + timing.latency_std_s * rng.standard_normal(), 0.0)
        images: list[np.ndarray | None] = []
        for i in range(len(self._names)):
            if rng.random() < timing.drop_probability:
                images.append(None)
                continue
            rgba = self.get_input_port(i).Eval(context).data
            image = to_grey(rgba)
            if timing.noise_std > 0.0:
                image = add_noise(image, self._noise_bank(image.size), rng)
            image.flags.writeable = False
            images.append(image)
        images, latency, last_images = self._apply_faults(t, images, latency, last_images)
        t_delivered = max(t + latency, t_last_delivery)
        frame = CameraFrame(seq, t, t_delivered, self._names, tuple(images))
        return frame, interval, sum(image is None for image in images), last_images

    def _apply_faults(self, t: float, images: list[np.ndarray | None], latency: float,
                      last_images: tuple[np.ndarray | None, ...]
                      ) -> tuple[list[np.ndarray | None], float, tuple[np.ndarray | None, ...]]:
        """The frame acquired at t as the faults active then leave it (module docstring)."""
        active = [f for f in self._faults if f.active(t)]
        latency += sum(f.delay_s for f in active if f.kind == "delay")
        kept = list(last_images)
        for i, name in enumerate(self._names):
            kinds = {f.kind for f in active if f.hits(name)}
            if "freeze" in kinds:
                images[i] = last_images[i]  # None if the camera had not delivered yet
            elif "blackout" in kinds:
                images[i] = None
            elif images[i] is not None:
                kept[i] = images[i]
        return images, latency, tuple(kept)

    def _poll(self, context: Context, state: State) -> EventStatus:
        s = before = self._source_state(context)
        t = context.get_time()
        half_tick = 0.5 * self._tick
        if t >= s.next_acquisition - half_tick:
            last = s.in_flight[-1].t_delivered if s.in_flight else (
                s.latest.t_delivered if s.latest else -np.inf)
            frame, interval, dropped, kept = self._acquire(context, s.next_seq, t, last,
                                                           s.last_images)
            s = replace(s, next_acquisition=t + interval, next_seq=s.next_seq + 1,
                        in_flight=s.in_flight + (frame,), captured=s.captured + 1,
                        dropped_images=s.dropped_images + dropped, last_images=kept)
        arrived = [f for f in s.in_flight if f.t_delivered <= t + half_tick]
        if arrived:
            s = replace(s, in_flight=s.in_flight[len(arrived):], latest=arrived[-1],
                        delivered=s.delivered + len(arrived))
        return write_if_changed(state, self._state, before, s)  # most ticks: unchanged

    def _calc_frame(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._source_state(context).latest)

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        s = self._source_state(context)
        output.SetFromVector([s.captured, s.delivered, s.dropped_images])
