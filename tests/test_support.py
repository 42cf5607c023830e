"""drake_swing.testing.support's hard timeout: nothing the code under test catches hides it."""

import time

import pytest

from drake_swing.alarm import Alarm
from drake_swing.testing.support import hard_timeout, wait_catching


@pytest.mark.parametrize("catch", [TimeoutError, OSError, Exception])
def test_the_alarm_passes_the_code_under_tests_handlers(catch):
    # Raised through the handlers (not the one raised after a body it could not interrupt,
    # which goes on: "... (the alarm was caught and ignored)").
    with pytest.raises(Alarm, match=r"0\.1 s: the driver or run hangs$"), hard_timeout(0.1):
        wait_catching(catch, 2.0)


def test_an_alarm_caught_by_a_bare_except_still_fails_at_the_end():
    with pytest.raises(Alarm, match="caught and ignored"), hard_timeout(0.1):
        wait_catching(BaseException, 0.5)


def test_a_body_within_its_time_passes():
    with hard_timeout(5.0):
        time.sleep(0.01)


def test_an_alarm_turned_into_another_error_is_still_the_timeout():
    def convert() -> None:
        try:
            time.sleep(2.0)
        except BaseException as e:  # e.g. a pipe's error re-raised as the product's own
            raise RuntimeError("camera rig stopped") from e

    with pytest.raises(Alarm, match="the alarm became RuntimeError"), hard_timeout(0.1):
        convert()
