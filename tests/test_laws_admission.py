"""The start rule of laws whose tick cannot be stopped once started
(controller/laws/admission.py), fed times directly: no assertion depends on this machine's
speed (the mink peer's use of it: tests/test_laws_mink.py)."""

from __future__ import annotations

import pytest

from controller.errors import ConfigError
from controller.laws.admission import Admission

S = 1_000_000_000  # ns per s


def _learned(cpu_s: float, window: int = 4, learn: int = 4, fit: float = 1.0) -> Admission:
    rule = Admission(window, learn, fit, retry_s=1.0)
    for _ in range(learn):
        assert rule.admits(1e-9, 0)  # learning: whatever is left
        rule.ran(cpu_s, None)
    return rule


def test_expectation_is_the_median_of_the_window():
    rule = Admission(window=3, learn=0, fit=1.0, retry_s=1.0)
    assert rule.expected_s == 0.0
    for cpu, median in ((5.0, 5.0), (1.0, 3.0), (3.0, 3.0), (100.0, 3.0), (0.5, 3.0)):
        rule.ran(cpu, None)
        assert rule.expected_s == median  # the last 3 only: (3, 100, 0.5) -> 3


def test_without_a_budget_or_while_learning_every_tick_starts():
    rule = Admission(window=2, learn=3, fit=1.0, retry_s=1.0)
    for _ in range(3):
        assert rule.admits(0.0, 0)
        rule.ran(10.0, 0.0)
    assert rule.admits(None, 0)  # no budget: offline
    assert not rule.admits(1.0, 0)  # learnt: 10 s expected, 1 s left
    assert rule.skipped == 1


@pytest.mark.parametrize(
    ("fit", "left_s", "starts"),
    [(1.0, 2.0, True), (1.0, 1.99, False), (1.5, 1.34, True), (1.5, 1.33, False)],
)
def test_a_tick_starts_when_expected_within_fit_times_the_time_left(fit, left_s, starts):
    rule = _learned(2.0, fit=fit)
    rule.started(0)
    assert rule.admits(left_s, 1) is starts
    assert rule.skipped == (0 if starts else 1)


def test_a_held_law_probes_once_per_retry_interval():
    rule = _learned(2.0)
    rule.started(0)
    assert not rule.admits(1.0, S // 2)  # half a second after the last start
    assert rule.admits(1.0, S)  # the retry interval has passed: a probe
    rule.started(S)
    assert not rule.admits(1.0, S + 1)  # and the next probe is a whole interval later
    assert rule.skipped == 2


def test_a_probe_that_fits_starts_a_new_window():
    rule = _learned(2.0, window=4, learn=4)
    rule.started(0)
    assert rule.admits(1.0, S)  # a probe, 1 s left, 2 s expected
    rule.started(S)
    rule.ran(0.5, 1.0)  # it took 0.5 s: it fitted
    assert rule.expected_s == 0.5  # the slow ticks are forgotten
    assert rule.admits(0.5, S + 1)  # the next ones start while they are expected to fit
    rule.ran(0.9, 0.5)  # one that did not fit
    assert rule.expected_s == 0.7  # the new window: (0.5, 0.9)
    assert not rule.admits(0.5, S + 2)  # held off again, without a burst of ticks


def test_a_probe_that_does_not_fit_keeps_the_window():
    rule = _learned(2.0)
    rule.ran(1.5, 1.0)  # a probe with 1 s that took 1.5 s: one more sample
    assert rule.expected_s == 2.0  # median of (2, 2, 2, 1.5)
    assert not rule.admits(1.0, 1)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [({"window": 0}, "window"), ({"learn": -1}, "learn"), ({"fit": 0.0}, "fit"),
     ({"fit": float("nan")}, "fit"), ({"retry_s": 0.0}, "retry_s")],
)  # fmt: skip
def test_bad_arguments_are_refused_naming_the_field(kwargs, field):
    args = {"window": 8, "learn": 8, "fit": 1.0, "retry_s": 2.0, **kwargs}
    with pytest.raises(ConfigError, match=field):
        Admission(**args)
