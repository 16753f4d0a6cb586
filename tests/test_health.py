"""The runner's health monitor: covariance levels and input gaps, relative to the stream's own rhythm."""

from __future__ import annotations

import numpy as np

from fgloc.estimators.base import Estimate, HealthMonitor
from fgloc.types import OdomRecord

S = 1_000_000_000


def _odom(stamp_ns: int) -> OdomRecord:
    z = np.zeros(3)
    return OdomRecord(stamp_ns, z, np.array([0.0, 0.0, 0.0, 1.0]), z, z, np.eye(6), np.eye(6))


def _status_after(monitor: HealthMonitor, stamp_ns: int) -> str:
    return monitor.update(Estimate(stamp_ns, np.eye(4), np.eye(6) * 1e-4))[1]


def test_a_gap_is_flagged_against_the_absolute_bound_on_a_steady_stream():
    m = HealthMonitor()
    t = 0
    for _ in range(300):  # 10 Hz
        t += S // 10
        m.note_record(_odom(t))
    assert _status_after(m, t) == "ok"
    t += int(0.8 * S)
    m.note_record(_odom(t))
    assert _status_after(m, t) == "degraded"


def test_routine_pauses_of_a_bursty_recording_are_not_gaps_but_a_long_one_is():
    """intel's CARMEN log: bursts of odometry 1 ms apart, then pauses of 0.4-0.8 s, all along."""
    rng = np.random.default_rng(0)
    m = HealthMonitor()
    t, flagged = 0, 0
    for i in range(2000):
        t += int(rng.uniform(0.4, 0.8) * S) if i % 3 == 0 else S // 1000
        m.note_record(_odom(t))
        flagged += i > 300 and _status_after(m, t) != "ok"
    assert flagged == 0
    t += 4 * S
    m.note_record(_odom(t))
    assert _status_after(m, t) == "degraded"


def test_gaps_are_matched_to_estimates_by_stamp_so_a_batch_method_is_judged_right():
    """A batch method emits every estimate after the last record: only the estimates inside the
    hold after a gap are degraded, not everything before the last gap."""
    m = HealthMonitor()
    stamps = [i * S // 10 for i in range(100)] + [20 * S + i * S // 10 for i in range(100)]  # a 10 s gap at 10 s
    for t in stamps:
        m.note_record(_odom(t))
    status = [_status_after(m, t) for t in stamps]
    assert status[:100] == ["ok"] * 100
    assert status[100] == "degraded" and status[109] == "degraded" and status[111:] == ["ok"] * 89
