"""A wall-clock alarm that the code under it cannot hide (SIGALRM; the main thread only).

`with alarm(seconds, message):` raises `Alarm(message)` in the main thread once `seconds` have
passed, wherever it is then. Code under an alarm catches exceptions of its own, so:

- `Alarm` is a BaseException, as KeyboardInterrupt is: an `except Exception` (tqdm has one
  around the start of its monitor thread) or an `except OSError` (TimeoutError is one) lets it
  through.
- It is remembered when it fires. If the body then ends normally (a bare `except:` or a
  finaliser swallowed it) or with another exception (an extension module that reports the
  interruption as an error of its own, code that re-raises it as its own error), leaving the
  `with` raises `Alarm` all the same.
- With `repeat_s` it fires again that often until the body has ended, so a body that swallowed
  it once is still stopped.

The sweep's per-trial timeout (drake_swing.sweeps.executors) and the tests' hard timeout
(drake_swing.testing.support) are both this alarm.
"""

import signal
from collections.abc import Iterator
from contextlib import contextmanager


class Alarm(BaseException):
    """The alarm went off (module docstring: why a BaseException)."""


@contextmanager
def alarm(seconds: float, message: str, repeat_s: float = 0.0) -> Iterator[None]:
    """Raises Alarm(message) after `seconds` of wall time (then every `repeat_s`, if > 0)."""
    fired = []

    def on_alarm(signum: int, frame: object) -> None:
        fired.append(signum)
        raise Alarm(message)

    previous = signal.signal(signal.SIGALRM, on_alarm)
    try:
        signal.setitimer(signal.ITIMER_REAL, seconds, repeat_s)
        try:
            yield
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
    except Alarm:
        raise
    except BaseException as e:
        if fired:  # caught and turned into another error
            raise Alarm(f"{message} (the alarm became {e!r})") from e
        raise
    finally:
        # Again: the alarm can interrupt the inner `finally` before it disarmed the timer, and
        # a timer left armed would meet the previous handler (by default, the process ends).
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGALRM, previous)
    if fired:  # the body ended normally, so something caught even a BaseException
        raise Alarm(f"{message} (the alarm was caught and ignored)")
