"""Repairs shared by every reader: time order, duplicate stamps, unusable values.

What can be repaired is repaired and counted on the SensorLog (one warning line per kind of
repair, printed at the end of the run); nothing here raises.
"""

from __future__ import annotations

import numpy as np

from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, SensorLog

__all__ = ["tidy_stream", "finite_record"]


def finite_record(record: Record) -> bool:
    """False when a record holds NaN / inf where a number is needed (scan ranges excepted:
    a non-finite range is a no-return)."""
    if isinstance(record, OdomRecord):
        return bool(
            np.all(np.isfinite(record.position))
            and np.all(np.isfinite(record.orientation))
            and np.linalg.norm(record.orientation) > 0
            and np.all(np.isfinite(record.linear_velocity))
            and np.all(np.isfinite(record.angular_velocity))
        )
    if isinstance(record, ImuRecord):
        return bool(np.all(np.isfinite(record.angular_velocity)) and np.all(np.isfinite(record.linear_acceleration)))
    return bool(
        np.isfinite(record.angle_min)
        and np.isfinite(record.angle_increment)
        and record.angle_increment != 0
        and np.isfinite(record.range_max)
        and record.range_max > 0
    )


def tidy_stream(records: list[Record], label: str, log: SensorLog) -> list[Record]:
    """Sort `records` by stamp, drop duplicates (first kept) and unusable records, and count
    beams that are no-returns by ROS's definition. `label` names the topic in warnings."""
    usable = [r for r in records if finite_record(r)]
    if len(usable) < len(records):
        log.warn(f"{label}: messages with NaN / inf values dropped", len(records) - len(usable))
    stamps = np.fromiter((r.stamp_ns for r in usable), dtype=np.int64, count=len(usable))
    if len(stamps) > 1 and np.any(np.diff(stamps) < 0):
        log.warn(f"{label}: messages out of time order re-sorted", int(np.sum(np.diff(stamps) < 0)))
        order = np.argsort(stamps, kind="stable")
        usable = [usable[i] for i in order]
        stamps = stamps[order]
    if len(stamps) > 1:
        keep = np.concatenate([[True], np.diff(stamps) > 0])
        if not keep.all():
            log.warn(f"{label}: messages with duplicate stamps dropped", int((~keep).sum()))
            usable = [r for r, k in zip(usable, keep) if k]
    if usable and isinstance(usable[0], ScanRecord):
        nonempty = [r for r in usable if len(r.ranges) > 0]
        if len(nonempty) < len(usable):
            log.warn(f"{label}: zero-length scans skipped", len(usable) - len(nonempty))
        invalid = sum(int(len(r.ranges) - np.count_nonzero(r.valid)) for r in nonempty)
        if invalid:
            log.warn(f"{label}: beams NaN, inf or outside [range_min, range_max] read as no-returns", invalid)
        usable = nonempty
    return usable
