"""Hostile and careless inputs (issue 21): each case crafted in a scratch folder, run as
`fgloc ...` in a subprocess (peak memory capped by RLIMIT_AS, 60 s timeout), with its exit code,
first stderr line, wall time, peak RSS, and whether an input file changed or an output was left.

    python benchmarks/hostile.py --code /path/to/repo --scratch /tmp/x --out result.md

`--code` is the repository whose fgloc runs (put first on PYTHONPATH), so the same cases can
be measured on two commits.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE / "tests"))

MEM_LIMIT = 3 << 30  # a run that needs more is stopped (and reported as MemoryError / killed)
TIMEOUT_S = 60

BOMB_YAML = "a0: &a0 [x, x, x]\n" + "".join(f"a{i}: &a{i} [*a{i-1}, *a{i-1}, *a{i-1}]\n" for i in range(1, 33))


def _digest(paths) -> dict:
    out = {}
    for p in paths:
        p = Path(p)
        if p.is_file():
            out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif p.is_dir():
            for q in sorted(p.rglob("*")):
                if q.is_file():
                    out[str(q)] = hashlib.sha256(q.read_bytes()).hexdigest()
    return out


# The run goes through a small launcher: a process's peak RSS counts the memory of whatever it
# was forked from (the kernel carries the high-water mark across exec), so fgloc is started by
# a fresh, small Python that reports the exit status and peak of its own child.
LAUNCHER = r"""
import json, os, resource, signal, subprocess, sys
resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[2]), int(sys.argv[2])))
child = None
for s in (signal.SIGINT, signal.SIGTERM):  # set before the spawn: the child starts with the default
    signal.signal(s, lambda n, f: child.send_signal(n))  # dispositions, not this driver's (nohup: ignored)
child = subprocess.Popen(sys.argv[3:])
_, status, usage = os.wait4(child.pid, 0)
with open(sys.argv[1], "w") as fh:
    json.dump([os.waitstatus_to_exitcode(status), usage.ru_maxrss / 1024], fh)
"""


def run(code: Path, args, *, cwd=None, interrupt_after=None, sig=signal.SIGINT):
    import json
    import tempfile
    import threading

    env = {**os.environ, "PYTHONPATH": str(code)}
    fd, report = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    t0 = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", LAUNCHER, report, str(MEM_LIMIT), sys.executable, "-m", "fgloc.cli.main",
                             *map(str, args)], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    if interrupt_after is not None:
        time.sleep(interrupt_after)
        if proc.poll() is None:
            proc.send_signal(sig)
    timer = threading.Timer(TIMEOUT_S, lambda: os.killpg(proc.pid, signal.SIGKILL))
    timer.start()
    out, err = proc.communicate()
    timed_out = not timer.is_alive()
    timer.cancel()
    wall = time.monotonic() - t0
    try:
        code_, peak = json.loads(Path(report).read_text())
    except ValueError:  # the launcher was killed (timeout)
        code_, peak = -9, float("nan")
    os.unlink(report)
    return code_, out.decode(errors="replace"), err.decode(errors="replace"), wall, timed_out, peak


# --------------------------------------------------------------------------- crafting
def tiny_ros2(path: Path, **edit):
    from badinput_tools import ros2_bag, tiny_records

    result = tiny_records(**edit)
    return ros2_bag(path, result)


def ros1(path: Path, messages=None):
    from bagtools import simple_log, write_ros1

    return write_ros1(path, messages if messages is not None else simple_log(n=20))


def map_files(folder: Path, cells: str = "free") -> Path:
    import numpy as np

    from fgloc.io.mapfile import write_pgm

    folder.mkdir(parents=True, exist_ok=True)
    shade = {"free": 254, "unknown": 205}[cells]
    img = np.full((60, 60), shade, np.uint8)
    if cells == "free":
        img[0, :] = img[-1, :] = img[:, 0] = img[:, -1] = 0
    write_pgm(folder / "m.pgm", img)
    (folder / "m.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [-1.0, -3.0, 0.0]\nnegate: 0\n"
                                   "occupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return folder / "m.yaml"


def tum(path: Path, rows):
    path.write_text("".join(f"{t} {x} 0 0 0 0 0 1\n" for t, x in rows))
    return path


def bz2_bomb_ros1(path: Path, inflated: int = 1_000_000_000) -> Path:
    import bz2

    from bagtools import simple_log
    from rosbags.rosbag1 import Writer

    from bagtools import TS

    block = bz2.compress(b"\0" * 100_000_000, 9)
    bomb = block * (inflated // 100_000_000)
    writer = Writer(path)
    writer.set_compression(Writer.CompressionFormat.BZ2)
    writer.compressor = lambda data: bomb
    writer.open()
    conns = {}
    for topic, msgtype, t, msg in simple_log(n=5):
        if topic not in conns:
            conns[topic] = writer.add_connection(topic, msgtype, typestore=TS)
        writer.write(conns[topic], int(t), TS.serialize_ros1(msg, msgtype))
    writer.close()
    return path


def zstd_bomb_ros2(path: Path, inflated: int = 1_000_000_000) -> Path:
    try:
        from compression import zstd
    except ImportError:
        from backports import zstd
    from rosbags.rosbag2 import Writer

    bag = tiny_ros2(path)
    db = next(bag.glob("*.db3"))
    frame = zstd.compress(b"\0" * 100_000_000)
    con = sqlite3.connect(db)
    for rowid, data in con.execute("SELECT id, data FROM messages").fetchall():  # message-mode compression
        con.execute("UPDATE messages SET data = ? WHERE id = ?", (zstd.compress(data), rowid))
    con.execute("UPDATE messages SET data = ? WHERE id = (SELECT min(id) FROM messages)", (frame * (inflated // 100_000_000),))
    con.commit()
    con.close()
    meta = bag / "metadata.yaml"
    text = meta.read_text().replace("compression_format: ''", "compression_format: zstd").replace(
        "compression_mode: ''", "compression_mode: message")
    meta.write_text(text)
    _ = Writer
    return bag


# --------------------------------------------------------------------------- cases
def cases(scratch: Path, sim: Path):
    """(name, setup(folder) -> dict(args, inputs, cwd?, interrupt?, leftovers?))."""
    c = []

    def add(name):
        def deco(fn):
            c.append((name, fn))
            return fn
        return deco

    @add("--out equal to the input bag")
    def _(d):
        bag = ros1(d / "g.bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", bag], inputs=[bag])

    @add("--timing equal to --out")
    def _(d):
        bag = ros1(d / "g.bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "e.tum", "--timing", d / "e.tum"], inputs=[bag],
                    check=lambda: ("no e.tum written" if not (d / "e.tum").exists() else
                                   "e.tum holds the timing JSON" if (d / "e.tum").read_text().startswith("{") else "e.tum is TUM"))

    @add("--out equal to the --map YAML")
    def _(d):
        bag, m = ros1(d / "g.bag"), map_files(d / "map")
        return dict(args=["localize", bag, "--method", "mcl", "--map", m, "--initial-pose", "0", "0", "0", "--out", m], inputs=[bag, d / "map"])

    @add("evaluate --json equal to the ground truth")
    def _(d):
        gt, est = tum(d / "gt.tum", [(i, 0.1 * i) for i in range(10)]), tum(d / "est.tum", [(i, 0.1 * i + 0.01) for i in range(10)])
        return dict(args=["evaluate", gt, est, "--json", gt], inputs=[gt, est])

    @add("simulate DIR --overwrite on a folder with a user's file")
    def _(d):
        (d / "thesis").mkdir()
        (d / "thesis" / "thesis.tex").write_text("\\documentclass{article}\n")
        return dict(args=["simulate", d / "thesis", "--route", "straight", "--overwrite"], inputs=[d / "thesis"])

    @add("simulate . --overwrite")
    def _(d):
        (d / "work").mkdir()
        (d / "work" / "notes.txt").write_text("mine\n")
        return dict(args=["simulate", ".", "--route", "straight", "--overwrite"], cwd=d / "work", inputs=[d / "work"])

    @add("SIGINT during localize (fg)")
    def _(d):
        return dict(args=["localize", sim / "bag", "--method", "fg", "--map", sim / "map.yaml", "--initial-pose", "1", "5.25", "0", "--out", d / "fg.tum"],
                    interrupt=6, inputs=[sim], leftovers=d)

    @add("SIGTERM during localize (fg)")
    def _(d):
        return dict(args=["localize", sim / "bag", "--method", "fg", "--map", sim / "map.yaml", "--initial-pose", "1", "5.25", "0", "--out", d / "fg.tum"],
                    interrupt=6, sig=signal.SIGTERM, inputs=[sim], leftovers=d)

    @add("SIGINT during compare")
    def _(d):
        return dict(args=["compare", sim / "bag", "--methods", "odom,fg", "--map", sim / "map.yaml", "--initial-pose", "1", "5.25", "0", "--out", d / "rep"],
                    interrupt=8, inputs=[sim], leftovers=d)

    @add("failed compare (second method fails)")
    def _(d):
        bag, m = ros1(d / "g.bag"), map_files(d / "map", "unknown")
        return dict(args=["compare", bag, "--methods", "odom,fg", "--map", m, "--initial-pose", "0", "0", "0", "--out", d / "rep"], inputs=[bag], leftovers=d)

    @add("compare into an earlier report folder")
    def _(d):
        bag = ros1(d / "g.bag")
        r = subprocess.run([sys.executable, "-m", "fgloc.cli.main", "compare", str(bag), "--methods", "odom,ekf", "--out", str(d / "rep")],
                           env={**os.environ, "PYTHONPATH": str(CODE)}, capture_output=True)
        assert r.returncode == 0, r.stderr
        return dict(args=["compare", bag, "--methods", "odom", "--out", d / "rep"], inputs=[bag],
                    check=lambda: "stale ekf.tum left" if (d / "rep" / "ekf.tum").exists() else "no stale files")

    bomb_docs = {
        "map YAML": "image: *a32\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        "RL config": "ekf_filter_node:\n  ros__parameters:\n    frequency: *a32\n",
        "nav2 config": "amcl:\n  ros__parameters:\n    alpha1: *a32\n",
    }
    for where, method, flag in (("map YAML", "mcl", "--map"), ("RL config", "ekf", "--config"), ("nav2 config", "mcl", "--config")):
        @add(f"YAML alias bomb (96 aliases, 5.6e15 leaves) as {where}")
        def _(d, where=where, method=method, flag=flag):
            bag = ros1(d / "g.bag")
            bomb = d / "bomb.yaml"
            bomb.write_text(BOMB_YAML + bomb_docs[where])
            args = ["localize", bag, "--method", method, "--out", d / "e.tum", "--initial-pose", "0", "0", "0"]
            if flag == "--map":
                args += ["--map", bomb]
            else:
                args += ["--config", bomb] + (["--map", map_files(d / "map")] if method == "mcl" else [])
            return dict(args=args, inputs=[bag, bomb])

    @add("YAML alias bomb in a ROS 2 bag's metadata.yaml")
    def _(d):
        bag = tiny_ros2(d / "bag")
        meta = bag / "metadata.yaml"
        meta.write_text(BOMB_YAML + meta.read_text().replace("ros_distro: ", "ros_distro: *a32\n  old_distro: ", 1)
                        if "ros_distro: " in meta.read_text() else BOMB_YAML + meta.read_text() + "  custom_data: *a32\n")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "e.tum"], inputs=[bag])

    for what in ("--config", "--map", ".db3"):
        @add(f"FIFO as {what}")
        def _(d, what=what):
            fifo = d / ("fifo.db3" if what == ".db3" else "fifo.yaml")
            if what == ".db3":
                bag = tiny_ros2(d / "bag")
                db = next(bag.glob("*.db3"))
                db.unlink()
                os.mkfifo(db)
                return dict(args=["localize", db, "--method", "odom", "--out", d / "e.tum"], inputs=[])
            os.mkfifo(fifo)
            bag = ros1(d / "g.bag")
            extra = ["--config", fifo] if what == "--config" else ["--map", fifo, "--initial-pose", "0", "0", "0"]
            return dict(args=["localize", bag, "--method", "mcl" if what == "--map" else "odom", "--out", d / "e.tum", *extra], inputs=[bag])

    @add("PNG map of 9999 x 9999 (120 KB)")
    def _(d):
        from PIL import Image

        Image.new("L", (9999, 9999), 254).save(d / "m.png", optimize=True)
        (d / "m.yaml").write_text("image: m.png\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
        bag = ros1(d / "g.bag")
        return dict(args=["localize", bag, "--method", "mcl", "--map", d / "m.yaml", "--initial-pose", "1", "1", "0", "--out", d / "e.tum"],
                    inputs=[bag, d / "m.png"])

    @add("ROS 1 bz2 chunk inflating to 1 GB")
    def _(d):
        bag = bz2_bomb_ros1(d / "b.bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "e.tum"], inputs=[bag])

    @add("ROS 2 zstd message inflating to 1 GB")
    def _(d):
        bag = zstd_bomb_ros2(d / "bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "e.tum"], inputs=[bag])

    @add("gzip'd CARMEN log (0.8 MB) inflating to 280 MB")
    def _(d):
        import gzip

        with gzip.open(d / "bomb.log.gz", "wb", compresslevel=9) as fh:
            for _ in range(65):
                fh.write(b"ODOM 0.0 0.0 0.0 0.0 0.0 0.0 1000.0 host 0\n" * 100_000)
        return dict(args=["localize", d / "bomb.log.gz", "--method", "odom", "--out", d / "e.tum"], inputs=[d / "bomb.log.gz"])

    @add("evaluate two 300k-pose TUM files (memory per pose)")
    def _(d):
        rows = "".join(f"{1000 + i * 0.01:.2f} {i * 1e-3:.3f} 0 0 0 0 0 1\n" for i in range(300_000))
        (d / "a.tum").write_text(rows)
        (d / "b.tum").write_text(rows)
        return dict(args=["evaluate", d / "a.tum", d / "b.tum"], inputs=[d / "a.tum", d / "b.tum"])

    @add("all-unknown map with fg")
    def _(d):
        bag, m = ros1(d / "g.bag"), map_files(d / "map", "unknown")
        return dict(args=["localize", bag, "--method", "fg", "--map", m, "--initial-pose", "0", "0", "0", "--out", d / "e.tum"], inputs=[bag])

    for method in ("fg", "mcl", "odom"):
        for pose in (("nan", "nan", "nan"), ("inf", "0", "0")):
            @add(f"--initial-pose {' '.join(pose)} ({method})")
            def _(d, method=method, pose=pose):
                bag = ros1(d / "g.bag")
                extra = ["--map", map_files(d / "map")] if method != "odom" else []
                return dict(args=["localize", bag, "--method", method, *extra, "--initial-pose", *pose, "--out", d / "e.tum"], inputs=[bag])

    for method in ("fg", "odom"):
        @add(f"odometry at x = 1e300 ({method})")
        def _(d, method=method):
            from bagtools import odometry, simple_log

            msgs = simple_log(n=20)
            i = next(k for k, m in enumerate(msgs) if m[0] == "/odom" and k > 10)
            topic, mt, t, _ = msgs[i]
            msgs[i] = (topic, mt, t, odometry(t, 1e300, 0.0, 0.0))
            bag = ros1(d / "g.bag", msgs)
            extra = ["--map", map_files(d / "map"), "--initial-pose", "0", "0", "0"] if method == "fg" else []
            return dict(args=["localize", bag, "--method", method, *extra, "--out", d / "e.tum"], inputs=[bag],
                        check=lambda: _tum_sane(d / "e.tum"))

    @add("unwritable --out (/proc/version)")
    def _(d):
        bag = ros1(d / "g.bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", "/proc/version"], inputs=[bag])

    @add("unwritable --timing (under a file)")
    def _(d):
        bag = ros1(d / "g.bag")
        (d / "file").write_text("x")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "e.tum", "--timing", d / "file" / "t.json"], inputs=[bag, d / "file"],
                    leftovers=d)

    @add("--out an existing folder")
    def _(d):
        bag = ros1(d / "g.bag")
        (d / "folder").mkdir()
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "folder"], inputs=[bag])

    @add("--out through a symlink")
    def _(d):
        bag = ros1(d / "g.bag")
        (d / "real.tum").write_text("")
        (d / "link.tum").symlink_to("real.tum")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "link.tum"], inputs=[bag],
                    check=lambda: ("symlink kept, target written" if (d / "link.tum").is_symlink() and (d / "real.tum").stat().st_size
                                   else "symlink replaced by a file"))

    @add("--out a FIFO")
    def _(d):
        bag = ros1(d / "g.bag")
        os.mkfifo(d / "pipe")
        reader = subprocess.Popen(["sh", "-c", f"cat {d / 'pipe'} > {d / 'got'}"])
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "pipe"], inputs=[bag], reader=reader,
                    check=lambda: ("FIFO kept, %d bytes through" % (d / "got").stat().st_size) if (d / "pipe").is_fifo() else "FIFO replaced by a file")

    @add("--out -")
    def _(d):
        bag = ros1(d / "g.bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", "-"], inputs=[bag], cwd=d,
                    check=lambda: "file named '-' written" if (d / "-").exists() else "no file '-'")

    @add("--out in a missing folder")
    def _(d):
        bag = ros1(d / "g.bag")
        return dict(args=["localize", bag, "--method", "odom", "--out", d / "missing" / "e.tum"], inputs=[bag],
                    check=lambda: "folder created" if (d / "missing").exists() else "no folder created")

    @add("scan frame changes mid-bag to a frame tf does not hold")
    def _(d):
        from bagtools import simple_log, scan

        msgs = simple_log(n=20)
        for k, (topic, mt, t, m) in enumerate(msgs):
            if topic == "/scan" and t > msgs[0][2] + 1_000_000_000:
                msgs[k] = (topic, mt, t, scan(t, [1.0, 2.0, 3.0, 2.0, 1.0], frame="laser_rear"))
        bag = ros1(d / "g.bag", msgs)
        return dict(args=["localize", bag, "--method", "fg", "--map", map_files(d / "map"), "--initial-pose", "0", "0", "0", "--out", d / "e.tum"], inputs=[bag])

    @add("tf_static quaternion (0, 0, 0, 0)")
    def _(d):
        from bagtools import T, header, simple_log, vec

        msgs = simple_log(n=20)
        tf = T["geometry_msgs/msg/Transform"](translation=vec(0.1, 0, 0), rotation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=0.0))
        ts = T["geometry_msgs/msg/TransformStamped"](header=header(msgs[0][2], "base_link"), child_frame_id="laser", transform=tf)
        msgs[0] = (msgs[0][0], msgs[0][1], msgs[0][2], T["tf2_msgs/msg/TFMessage"](transforms=[ts]))
        bag = ros1(d / "g.bag", msgs)
        return dict(args=["localize", bag, "--method", "mcl", "--map", map_files(d / "map"), "--initial-pose", "0", "0", "0", "--out", d / "e.tum"], inputs=[bag])

    @add("NaN in --calib values")
    def _(d):
        from fgloc.calib.model import Calibration  # noqa: F401

        bag = tiny_ros2(d / "bag")
        (d / "calib.yaml").write_text(_calib_text())
        return dict(args=["localize", bag, "--method", "ekf", "--calib", d / "calib.yaml", "--out", d / "e.tum"], inputs=[bag, d / "calib.yaml"])

    @add("evaluate with one pose at 1e300")
    def _(d):
        gt = tum(d / "gt.tum", [(i, 0.1 * i) for i in range(10)])
        est = tum(d / "est.tum", [(i, 1e300 if i == 5 else 0.1 * i) for i in range(10)])
        return dict(args=["evaluate", gt, est], inputs=[gt, est])

    @add("TUM read beside another run's .cov.csv")
    def _(d):
        bag = ros1(d / "g.bag")
        env = {**os.environ, "PYTHONPATH": str(CODE)}
        subprocess.run([sys.executable, "-m", "fgloc.cli.main", "localize", str(bag), "--method", "ekf", "--out", str(d / "e.tum")], env=env, check=True, capture_output=True)
        cov = (d / "e.cov.csv").read_bytes()
        subprocess.run([sys.executable, "-m", "fgloc.cli.main", "localize", str(bag), "--method", "odom", "--out", str(d / "e.tum")],
                       env=env, check=True, capture_output=True)
        (d / "e.cov.csv").write_bytes(cov)  # the other writer's sidecar won the race
        gt = tum(d / "gt.tum", [(1000 + i * 0.1, 0.1 * i) for i in range(20)])
        return dict(args=["evaluate", gt, d / "e.tum"], inputs=[gt])

    return c


def _calib_text() -> str:
    return "schema: fgloc.calib/1\nimu:\n  gyro_bias_rad_s: [.nan, 0.0, 0.0]\n"


def _tum_sane(path: Path) -> str:
    if not path.exists():
        return "no output"
    text = path.read_text()
    return "output holds NaN / huge numbers" if ("nan" in text or any(len(w) > 40 for w in text.split())) else "output sane"


CODE = HERE


def main() -> int:
    global CODE
    ap = argparse.ArgumentParser()
    ap.add_argument("--code", type=Path, default=HERE)
    ap.add_argument("--scratch", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("-k", default="")
    args = ap.parse_args()
    CODE = args.code.resolve()
    scratch = args.scratch.resolve()
    scratch.mkdir(parents=True, exist_ok=True)
    sim = scratch / "sim"
    if not (sim / "bag").exists():
        subprocess.run([sys.executable, "-m", "fgloc.cli.main", "simulate", str(sim)], env={**os.environ, "PYTHONPATH": str(CODE)}, check=True)
    rows = []
    for i, (name, setup) in enumerate(cases(scratch, sim)):
        if args.k and not any(k in name for k in args.k.split("|")):
            continue
        d = scratch / f"case{i:02d}"
        subprocess.run(["rm", "-rf", str(d)])
        d.mkdir()
        spec = setup(d)
        before = _digest(spec["inputs"])
        t0 = time.monotonic()
        code, out, err, wall, timed_out, peak = run(CODE, spec["args"], cwd=spec.get("cwd"), interrupt_after=spec.get("interrupt"),
                                              sig=spec.get("sig", signal.SIGINT))
        if spec.get("reader") is not None:
            try:
                spec["reader"].wait(timeout=5)
            except subprocess.TimeoutExpired:
                spec["reader"].kill()
        changed = before != _digest(spec["inputs"])
        lines = [ln for ln in err.splitlines() if ln.strip()]
        first = (lines[0] if lines else "")[:150].replace(str(d), "D").replace(str(scratch), "S").replace("|", "/")
        notes = []
        if timed_out:
            notes.append(f"killed after {TIMEOUT_S} s")
        if changed:
            notes.append("INPUT CHANGED")
        if len(lines) > 1:
            notes.append(f"{len(lines)} stderr lines")
        if spec.get("leftovers") is not None:
            left = sorted(p.name for p in Path(spec["leftovers"]).iterdir() if p.name not in ("g.bag", "map", "file"))
            notes.append("left: " + (", ".join(left) if left else "nothing"))
        if spec.get("check"):
            notes.append(spec["check"]())
        rows.append(f"| {name} | {code} | {wall:.1f} | {peak:.0f} | {first} | {'; '.join(notes)} |")
        print(rows[-1], flush=True)
        del t0
    header = ("| case | exit | wall s | peak MB | first stderr line | notes |\n|---|---|---|---|---|---|\n")
    args.out.write_text(header + "\n".join(rows) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
