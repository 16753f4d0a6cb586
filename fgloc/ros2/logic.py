"""The node's logic without ROS: records in (any arrival order across topics), poses out,
through the same streaming API as `fgloc localize` (`method_module(m).build(...)`,
`estimator.feed(record)`, `finish()`), so the node gives the poses `fgloc localize` gives on a
recording of the same messages.

Ordering. Topics arrive interleaved and a little out of stamp order; the estimator must see
them in stamp order (odometry before IMU before scans at equal stamps, as
`SensorLog.records()` orders them). A record is released once no stream seen so far can still
deliver an older one: each topic arrives in order, and a sensor publishes at a steady rate, so a
stream's next stamp comes no sooner than half its shortest recent interval after its newest
(waiting for the slowest stream's next message instead would add a whole scan period). A
stream from which nothing was received for `reorder_s` past its longest recent interval holds
nothing back (a sensor that went silent), judged only while messages are handled as they come
(after a busy spell the queues are worked off topic by topic, in turns); at the start, a
subscribed stream not seen yet is waited for as long. `flush()` releases everything (the node
calls it when nothing arrived for a while). A record older
than one already released is dropped and counted (`late`).

Start. The estimator is built when it has what `fgloc localize` would give it: a map and an
initial pose for the map-based methods (from /map and /initialpose, or parameters), and the
first message of every subscribed stream (a stream silent for `wait_s` of data is taken as
absent). Until then the newest `keep_s` of records are kept and fed once it is built. A new
initial pose or map later restarts the estimator from the next record (as AMCL re-initialises
its particles on /initialpose).

Deskewing. A scan with a time_increment (a spinning lidar's sweep) is deskewed as `fgloc
localize` deskews it (fgloc.deskew), with the odometry (and the gyro, for the rotation) over its
sweep: it is released once the odometry (and the IMU, when subscribed) has reached the end of
its sweep, which a driver publishing after the last beam lets happen within a message or two.
The gyro's bias is the mean rate over the IMU samples seen so far at standstill (offline it is
that of the whole log); `MethodOptions.deskew` False or the config's `input.deskew` false
switch it off.
"""

from __future__ import annotations

import heapq
import itertools
import logging
from collections import deque
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from fgloc.deskew import MIN_STILL_SAMPLES, deskew_scan, gyro_rate_z, integrated_yaw, odometry_track, still_intervals
from fgloc.errors import ConfigError
from fgloc.estimators import Estimate, MethodOptions, OdometryBuffer, method_module
from fgloc.estimators.base import HealthMonitor
from fgloc.io.tidy import finite_record
from fgloc.method_config import default_method_config
from fgloc.types import ImuRecord, OdomRecord, Record, ScanRecord, SensorLog

__all__ = ["KIND_RANK", "LocalizerLogic", "PoseOutput"]

log = logging.getLogger(__name__)

KIND_RANK = {OdomRecord: 0, ImuRecord: 1, ScanRecord: 2}
PERIOD_SAMPLES = 20  # intervals of a stream from which its shortest is taken
SWEEP_KEEP_NS = 2_000_000_000  # odometry / IMU kept behind the newest released record, for deskewing
KIND_NAME = {"odom": OdomRecord, "imu": ImuRecord, "scan": ScanRecord}


@dataclass(frozen=True, slots=True)
class PoseOutput:
    """What the node publishes for one estimate."""

    stamp_ns: int
    frame_id: str  # global frame (map) for map-based methods, odom frame for mapless ones
    pose: np.ndarray  # 4 x 4 of the base in frame_id
    covariance: np.ndarray | None  # 6 x 6 (x y z roll pitch yaw)
    map_to_odom: np.ndarray | None  # 4 x 4, map-based methods only
    status: str = "ok"  # HealthMonitor's: ok, degraded, lost
    reason: str = ""


class LocalizerLogic:
    def __init__(
        self,
        method: str,
        *,
        config: Any = None,
        options: MethodOptions | None = None,
        extrinsics: dict[str, np.ndarray] | None = None,
        use_map: bool | None = None,
        use_imu: bool = True,
        use_scan: bool = True,
        reorder_s: float = 0.1,
        wait_s: float = 1.0,
        keep_s: float = 10.0,
        global_frame: str = "map",
        odom_frame: str = "odom",
        base_frame: str = "base_link",
    ) -> None:
        self.module = method_module(method)
        self.method = method
        self.config = default_method_config(method) if config is None else config
        if getattr(self.config, "odom_source", "odom") == "ekf":
            raise ConfigError("odom_source ekf: mcl then computes its motion input from the whole recording, "
                              "which a live node does not have; use odom_source: odom", getattr(self.config, "source", None))
        self.options = options or MethodOptions()
        self.extrinsics = dict(extrinsics or {})
        # map-based: the method can use a map and one is given (or is to come on /map)
        self.map_based = self.module.MAP != "none" and (self.options.grid is not None if use_map is None else use_map)
        self.use_imu, self.use_scan = use_imu, use_scan or self.map_based
        self.frame_id = global_frame if self.map_based else odom_frame
        self.base_frame = base_frame
        self.reorder_s = reorder_s
        self.wait_ns, self.keep_ns = int(wait_s * 1e9), int(keep_s * 1e9)
        self.estimator = None
        self.health: HealthMonitor | None = None
        self.late = 0  # records dropped for arriving after newer ones were released
        self.invalid = 0  # records with NaN / inf where a number is needed
        self._queue: list[tuple[int, int, int, Record]] = []  # (stamp, kind rank, arrival, record)
        self._order = itertools.count()
        self._last_in: dict[type, int] = {}  # newest stamp queued per kind
        self._released = -1  # stamp of the newest record released
        self._arrived: dict[type, float] = {}  # reception time (s) of each stream's newest message
        self._first_arrival: float | None = None
        self._intervals: dict[type, deque] = {}  # the last PERIOD_SAMPLES stamp intervals per stream
        self._subscribed = {OdomRecord} | ({ImuRecord} if self.use_imu else set()) | ({ScanRecord} if self.use_scan else set())
        self._early: deque[Record] = deque()  # released before the estimator is built
        self._restart = False
        self._last_of: dict[type, Record] = {}  # the newest released record of each kind
        self._odom = OdometryBuffer()
        self.deskew = self.options.deskew and getattr(getattr(self.config, "input", None), "deskew", True)
        self._recent: dict[type, deque] = {OdomRecord: deque(), ImuRecord: deque()}  # released, for deskewing
        self._still_rate = [0.0, 0]  # sum and count of the gyro's z rate at standstill (its bias)

    # ---------------------------------------------------------------- inputs besides records
    def set_map(self, grid) -> None:
        restart = self.options.grid is not None
        self.options = replace(self.options, grid=grid)
        self._restart = self._restart or (restart and self.estimator is not None)

    def set_initial_pose(self, pose: tuple[float, float, float]) -> None:
        self.options = replace(self.options, initial_pose=tuple(float(v) for v in pose), global_start=False)
        self._restart = self.estimator is not None

    def waiting_for(self) -> str:
        """What the estimator still waits for ("" when it runs)."""
        if self.estimator is not None:
            return ""
        missing = []
        if self.map_based and self.options.grid is None:
            missing.append("a map")
        if self.map_based and self.options.initial_pose is None and not self.options.global_start \
                and not getattr(self.config, "set_initial_pose", False):
            missing.append("an initial pose")
        need = self._needed_kinds()
        have = {type(r) for r in self._early}
        missing += [f"the transform {self.base_frame} -> {f}" for f in sorted(self._unknown_frames())]
        missing += [f"{k.__name__.removesuffix('Record').lower()} messages" for k in sorted(need - have, key=KIND_RANK.get)]
        return ", ".join(missing)

    # ---------------------------------------------------------------- record flow
    def push(self, record: Record, received_s: float | None = None, now_s: float | None = None) -> list[PoseOutput]:
        """Queue a record received at `received_s` and handled at `now_s` (seconds on one
        clock: the node gives the middleware's reception time and the system time; defaults:
        the record's stamp, handled at once, as in a replay); release, in stamp order, those
        nothing older can still precede."""
        received = record.stamp_ns / 1e9 if received_s is None else received_s
        caught_up = (received if now_s is None else now_s) - received < self.reorder_s
        kind = type(record)
        if kind is ImuRecord and not self.use_imu or kind is ScanRecord and not self.use_scan:
            return []
        if not finite_record(record):
            self.invalid += 1
            return []
        if record.stamp_ns < self._released or record.stamp_ns == self._last_in.get(kind):
            self.late += 1  # older than what was fed already, or a repeat of its stream's newest stamp
            log.debug("late %s %d: released up to %d (%+.3f s)", kind.__name__, record.stamp_ns, self._released,
                      (record.stamp_ns - self._released) / 1e9)
            return []
        heapq.heappush(self._queue, (record.stamp_ns, KIND_RANK[kind], next(self._order), record))
        prev = self._last_in.get(kind)
        if prev is not None and record.stamp_ns > prev:
            self._intervals.setdefault(kind, deque(maxlen=PERIOD_SAMPLES)).append(record.stamp_ns - prev)
        self._last_in[kind] = max(record.stamp_ns, prev if prev is not None else -1)
        self._arrived[kind] = received
        if self._first_arrival is None:
            self._first_arrival = received
        # a stream that went silent holds nothing back; silence is judged only when messages are
        # handled as they come: after a busy spell the queued messages are handled topic by
        # topic in turns, one stream's stamps and reception times running ahead of another's
        live = [k for k in self._last_in if not caught_up or received - self._arrived[k] < self._silence_s(k)]
        watermark = min((self._last_in[k] + self._lead_ns(k) for k in live), default=-1)
        if len(self._last_in) < len(self._subscribed) and (not caught_up or received - self._first_arrival < self.reorder_s):
            watermark = -1  # at the start, a subscribed stream not seen yet may still come
        if len(live) < len(self._last_in) and self._queue and self._queue[0][0] <= watermark:
            log.debug("silent %s (received %.3f, handled %s): %s", [k.__name__ for k in self._last_in if k not in live],
                      received, now_s, {k.__name__: round(received - self._arrived[k], 3) for k in self._last_in})
        out: list[PoseOutput] = []
        while self._queue and self._queue[0][0] <= watermark and self._sweep_covered(self._queue[0][3], live):
            out += self._release(heapq.heappop(self._queue)[3])
        return out

    def _sweep_covered(self, record: Record, live: list[type]) -> bool:
        """False while `record` is a scan to deskew whose sweep the odometry (and a subscribed
        IMU) has not reached yet, from a stream that still sends."""
        end = self._sweep_end(record)
        if end is None:
            return True
        return all(self._last_in.get(k, -1) >= end for k in (OdomRecord, ImuRecord) if k in live and k in self._subscribed)

    def _sweep_end(self, record: Record) -> int | None:
        if not (self.deskew and isinstance(record, ScanRecord) and record.time_increment > 0.0 and record.beam_angles is None):
            return None
        return record.stamp_ns + int(round((len(record.ranges) - 1) * float(record.time_increment) * 1e9))

    def _silence_s(self, kind: type) -> float:
        """Nothing received from a stream for this long: it went silent (its longest recent
        interval, the pause it makes anyway, plus reorder_s)."""
        recent = self._intervals.get(kind)
        return (max(recent) / 1e9 if recent else 0.0) + self.reorder_s

    def _lead_ns(self, kind: type) -> int:
        """How far past its newest stamp a stream's next one cannot be: half its shortest recent
        interval (sensors publish at a steady rate; 0 until PERIOD_SAMPLES intervals are seen)."""
        recent = self._intervals.get(kind)
        return min(recent) // 2 if recent is not None and len(recent) == PERIOD_SAMPLES else 0

    def flush(self) -> list[PoseOutput]:
        """Release everything queued (nothing has arrived for a while)."""
        if self._queue:
            log.debug("flush: %d queued records released", len(self._queue))
        out: list[PoseOutput] = []
        while self._queue:
            out += self._release(heapq.heappop(self._queue)[3])
        return out

    def finish(self) -> list[PoseOutput]:
        """End of the stream: flush, and what the estimator still holds."""
        out = self.flush()
        if self.estimator is not None:
            out += [self._output(e) for e in self.estimator.finish()]
        return out

    @property
    def pending(self) -> int:
        return len(self._queue)

    # ---------------------------------------------------------------- internals
    def _needed_kinds(self) -> set[type]:
        need = {KIND_NAME[k] for k in self.module.REQUIRES} | {OdomRecord}
        return need | ({ScanRecord} if self.map_based else set())

    def _ready(self) -> bool:
        if self.map_based and self.options.grid is None:
            return False
        if self.map_based and self.options.initial_pose is None and not self.options.global_start \
                and not getattr(self.config, "set_initial_pose", False):
            return False
        have = {type(r) for r in self._early}
        if not self._needed_kinds() <= have:
            return False
        waited = self._early[-1].stamp_ns - self._early[0].stamp_ns >= self.wait_ns
        if self._unknown_frames() and not waited:
            return False
        wanted = {OdomRecord} | ({ScanRecord} if self.use_scan else set()) | ({ImuRecord} if self.use_imu else set())
        return wanted <= have or waited

    def _unknown_frames(self) -> set[str]:
        """Sensor frames of the records so far without an extrinsic (from /tf_static or static_tf)."""
        frames = {r.frame_id for r in self._early if isinstance(r, (ScanRecord, ImuRecord))}
        return frames - {"", self.base_frame} - set(self.extrinsics)

    def _build(self, first: dict[type, list[Record]]) -> None:
        sensor_log = SensorLog(source="ros2", odom=first.get(OdomRecord, []), imu=first.get(ImuRecord, []),
                               scans=first.get(ScanRecord, []), extrinsics=dict(self.extrinsics), base_frame=self.base_frame)
        log.debug("building the estimator (%s)", self.method)
        self.estimator = self.module.build(sensor_log, self.config, self.options)
        log.debug("estimator built")
        self.health = HealthMonitor(name=self.method)
        self._restart = False

    def _release(self, record: Record) -> list[PoseOutput]:
        self._released = record.stamp_ns
        if isinstance(record, OdomRecord):
            self._odom.add(record.stamp_ns, record.position, record.orientation)
        if self.deskew and type(record) in self._recent:
            self._remember(record)
        elif self._sweep_end(record) is not None:
            record = self._deskewed(record)
        if self._restart:
            log.info("%s: restarting (new initial pose or map)", self.method)
            self._build({k: [r] for k, r in self._last_of.items()})
        self._last_of[type(record)] = record
        if self.estimator is not None:
            return self._feed(record)
        self._early.append(record)
        while self._early[-1].stamp_ns - self._early[0].stamp_ns > self.keep_ns:
            self._early.popleft()
        if not self._ready():
            return []
        first: dict[type, list[Record]] = {}
        for r in self._early:
            first.setdefault(type(r), [r])
        self._build(first)
        out: list[PoseOutput] = []
        while self._early:
            out += self._feed(self._early.popleft())
        return out

    def _remember(self, record: Record) -> None:
        """Keep a released odometry / IMU record for the sweeps to come (and, at standstill by
        the odometry, the gyro's rate towards its bias)."""
        recent = self._recent[type(record)]
        recent.append(record)
        while recent[-1].stamp_ns - recent[0].stamp_ns > SWEEP_KEEP_NS:
            recent.popleft()
        odom = self._recent[OdomRecord]
        if isinstance(record, ImuRecord) and len(odom) >= 2 and record.frame_id in self._known_frames():
            if still_intervals(*odometry_track([odom[-2], odom[-1]]))[0]:
                self._still_rate[0] += float(gyro_rate_z([record], self._extrinsic(record.frame_id))[1][0])
                self._still_rate[1] += 1

    def _known_frames(self) -> set[str]:
        return {"", self.base_frame} | set(self.extrinsics)

    def _extrinsic(self, frame: str) -> np.ndarray:
        return np.eye(4) if frame in ("", self.base_frame) else self.extrinsics[frame]

    def _deskewed(self, scan: ScanRecord) -> ScanRecord:
        """`scan` deskewed with the odometry (released and queued) over its sweep, the rotation
        from the gyro when the IMU covers it (fgloc.deskew.deskew_scan)."""
        if scan.frame_id not in self._known_frames():
            return scan  # no extrinsic yet: the estimator drops such a scan anyway
        queued = sorted((r for *_, r in self._queue if type(r) in self._recent), key=lambda r: r.stamp_ns)
        odom = list(self._recent[OdomRecord]) + [r for r in queued if isinstance(r, OdomRecord)]
        if len(odom) < 2:
            return scan
        stamps, xyyaw = odometry_track(odom)
        gyro = None
        imu = list(self._recent[ImuRecord]) + [r for r in queued if isinstance(r, ImuRecord)]
        rotation = getattr(getattr(self.config, "input", None), "deskew_rotation", "imu")
        if rotation == "imu" and len(imu) >= 2 and imu[0].frame_id in self._known_frames():
            t, wz = gyro_rate_z(imu, self._extrinsic(imu[0].frame_id))
            total, n = self._still_rate
            if n >= MIN_STILL_SAMPLES:
                wz = wz - total / n
            gyro = (t, integrated_yaw(t, wz))
        return deskew_scan(scan, stamps, xyyaw, self._extrinsic(scan.frame_id), gyro)

    def _feed(self, record: Record) -> list[PoseOutput]:
        if not self.estimator.uses(record):
            return []
        self.health.note_record(record)
        return [self._output(e) for e in self.estimator.feed(record)]

    def _output(self, estimate: Estimate) -> PoseOutput:
        _, status, reason = self.health.update(estimate)
        map_to_odom = None
        if self.map_based and len(self._odom):
            map_to_odom = estimate.pose @ np.linalg.inv(self._odom.pose_at(estimate.stamp_ns))
        return PoseOutput(estimate.stamp_ns, self.frame_id, estimate.pose, estimate.covariance, map_to_odom, status, reason)
