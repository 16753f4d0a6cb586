"""`fgloc ros2`: the ROS 2 localization node (fgloc.ros2.node); registers on the main app."""

from __future__ import annotations

from typing import List, Optional

import typer

from fgloc.cli.main import _available_methods, _complete_method, _method_callback, app

__all__ = ["ros2"]


@app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})
def ros2(
    ctx: typer.Context,
    method: str = typer.Option("fg", "--method", callback=_method_callback, metavar="|".join(_available_methods()),
                               autocompletion=_complete_method, help="Estimator (fg: the factor graph)."),
    mode: str = typer.Option("online", help="online only (fg's batch mode needs the whole run)."),
    map_yaml: Optional[str] = typer.Option(None, "--map", help="map_server YAML instead of the map topic."),
    initial_pose: Optional[tuple[float, float, float]] = typer.Option(None, "--initial-pose", help="X Y YAW in the map (else /initialpose)."),
    global_: bool = typer.Option(False, "--global", help="Start pose unknown (map-based methods)."),
    config: Optional[str] = typer.Option(None, help="The method's config file (as localize --config)."),
    static_tf: Optional[List[str]] = typer.Option(None, "--static-tf", help="PARENT CHILD X Y Z ROLL PITCH YAW (8 words, repeatable; else /tf_static)."),
) -> None:
    """Run the localization node on ROS 2 (in place of nav2_amcl); needs the `ros` extra.

    Subscribes scan, odom, imu, map, initialpose, /tf_static; publishes amcl_pose, map -> odom
    on /tf and /diagnostics. Parameters by nav2_amcl's names follow --ros-args (docs/ros2.md).

    Example: fgloc ros2 --method fg --ros-args -p base_frame_id:=base_footprint -p scan_topic:=/scan
    """
    from fgloc.ros2.node import NodeSettings, run_node

    if mode != "online":
        raise typer.BadParameter("a live node runs online (fg's batch mode needs the whole run)", param_hint="--mode")
    settings = NodeSettings(method=method, mode=mode, config=config or "", map_yaml=map_yaml or "",
                            initial_pose=initial_pose, global_localization=global_, static_tf=list(static_tf or ()))
    _signals_stop_the_node()
    code = run_node(settings, list(ctx.args))
    if code:
        raise typer.Exit(code)


def _signals_stop_the_node() -> None:
    """A node runs until it is stopped: SIGINT (Ctrl-C, ros2 launch) and SIGTERM are its normal
    end (exit 0, as ROS nodes do), not an interrupted run; it writes no files to leave half-done.
    Both raise KeyboardInterrupt, which run_node takes as the stop. A signal the caller set to be
    ignored stays ignored."""
    import signal

    def stop(signum, frame):
        raise KeyboardInterrupt

    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, stop)
