"""The environment ROS 2's Python client needs when it comes from PyPI wheels (no ROS install).

The `ros-*` wheels put their shared libraries in `<prefix>/lib` and `site-packages/ros_*.libs`;
rclpy's C extension and the middleware (loaded by name at run time) are found only through
`LD_LIBRARY_PATH`, which the dynamic loader reads once, at process start. The wheels ship a
`.pth` hook (ros_wheels_bootstrapper) that re-executes every interpreter of the environment with
it set; `ros_environment()` computes the same for a child process (the tests' nodes), and keeps
whatever a sourced ROS install (`/opt/ros/*/setup.bash`) already set.

`RMW_IMPLEMENTATION` defaults to rmw_fastrtps_cpp, the only middleware the wheels provide.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path
from typing import Mapping

__all__ = ["DEFAULT_RMW", "isolated_environment", "library_dirs", "ros_environment"]

DEFAULT_RMW = "rmw_fastrtps_cpp"


def library_dirs(prefix: str | None = None) -> list[str]:
    """Folders holding the wheels' shared libraries: <prefix>/lib and site-packages/ros_*.libs."""
    prefix = prefix or sys.prefix
    site = Path(sysconfig.get_paths(vars={"base": prefix, "platbase": prefix})["platlib"])
    dirs = [str(Path(prefix) / "lib")]
    if site.is_dir():
        dirs += sorted(str(p) for p in site.glob("ros_*.libs") if p.is_dir())
    return dirs


def ros_environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """`base` (default os.environ) with the wheels' library folders on LD_LIBRARY_PATH (first,
    existing entries kept after them) and RMW_IMPLEMENTATION set when it is not."""
    env = dict(os.environ if base is None else base)
    have = [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p]
    env["LD_LIBRARY_PATH"] = os.pathsep.join([d for d in library_dirs() if d not in have] + have)
    env.setdefault("RMW_IMPLEMENTATION", DEFAULT_RMW)
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"  # the wheels' own hook: nothing left to do
    return env


def isolated_environment(domain_id: int, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """`ros_environment` on its own DDS domain, discovery limited to this machine (the
    variables of Humble and Iron - ROS_LOCALHOST_ONLY - and of Jazzy and later)."""
    if not 0 <= domain_id <= 101:
        raise ValueError(f"ROS_DOMAIN_ID must be 0..101 (0..232 minus the ports of other domains), got {domain_id}")
    env = ros_environment(base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated since Jazzy; warns when set with the range
    env.pop("ROS_STATIC_PEERS", None)
    return env
