"""Generate tf2_msgs/msg/TFMessage for a PyPI-only ROS 2 (no tf2_msgs wheel exists).

The message is one line (`geometry_msgs/TransformStamped[] transforms`, as in ROS 2's
tf2_msgs); the folder `tf2_msgs/` beside this file holds it with a package.xml and a
CMakeLists.txt that call rosidl_generate_interfaces as any ROS interface package does. This
module builds that package with CMake against the wheels' ament prefix (the environment's
sys.prefix) and installs it there, so `from tf2_msgs.msg import TFMessage` works and its type
name and hash match real tf2_msgs (RViz, tf2_ros and nav2 see our /tf).

Needs cmake, a C/C++ compiler and the generator wheels (the `ros` extra lists them).
Usage: python -m fgloc.ros2.tf2_build [--prefix DIR]   (about 30 s on 2 cores)
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from fgloc.errors import FglocError
from fgloc.ros2.env import ros_environment

__all__ = ["SOURCE", "build_tf2_msgs", "have_tf2_msgs"]

SOURCE = Path(__file__).with_name("tf2_msgs")


def have_tf2_msgs() -> bool:
    return importlib.util.find_spec("tf2_msgs") is not None


def build_tf2_msgs(prefix: str | Path | None = None, *, jobs: int = 2, quiet: bool = True) -> Path:
    """Build and install tf2_msgs into `prefix` (default sys.prefix); returns the prefix."""
    prefix = Path(prefix or sys.prefix)
    cmake = shutil.which("cmake")
    if cmake is None:
        raise FglocError("cmake not found: install it (apt-get install cmake, or pip install cmake) to build tf2_msgs")
    env = ros_environment()
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        parts = [p for p in env.get(var, "").split(os.pathsep) if p]
        env[var] = os.pathsep.join([str(prefix)] + [p for p in parts if p != str(prefix)])
    out = subprocess.DEVNULL if quiet else None
    with tempfile.TemporaryDirectory(prefix="fgloc-tf2-") as tmp:
        build = Path(tmp) / "build"
        build.mkdir()
        steps = [
            [cmake, str(SOURCE), f"-DCMAKE_INSTALL_PREFIX={prefix}", f"-DPython3_EXECUTABLE={sys.executable}",
             "-DBUILD_TESTING=OFF", "-DCMAKE_BUILD_TYPE=Release"],
            [cmake, "--build", ".", "--target", "install", "--", f"-j{jobs}"],
        ]
        for cmd in steps:
            done = subprocess.run(cmd, cwd=build, env=env, stdout=out, stderr=subprocess.PIPE, text=True)
            if done.returncode != 0:
                lines = done.stderr.strip().splitlines()
                errors = [ln.strip() for ln in lines if "rror" in ln] or lines[-3:]
                tail = " | ".join(errors[:3])
                raise FglocError(f"building tf2_msgs failed ({Path(cmd[0]).name} exit {done.returncode}): {tail}")
    return prefix


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prefix", default=None, help="install prefix (default: this Python's sys.prefix)")
    ap.add_argument("--force", action="store_true", help="build even when tf2_msgs is importable")
    ap.add_argument("--verbose", action="store_true", help="show CMake's and the compiler's output")
    args = ap.parse_args(argv)
    if have_tf2_msgs() and not args.force:
        print("tf2_msgs is already importable; nothing to do (--force rebuilds)")
        return 0
    try:
        print("building tf2_msgs (CMake, about 30 s)", flush=True)
        prefix = build_tf2_msgs(args.prefix, quiet=not args.verbose)
    except FglocError as err:
        print(f"fgloc: error: {err}", file=sys.stderr)
        return 1
    print(f"tf2_msgs installed into {prefix}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
