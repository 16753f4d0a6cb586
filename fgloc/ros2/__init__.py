"""fgloc on ROS 2: `fgloc ros2` (node.py), a nav2_amcl replacement, on the same streaming API
as `fgloc localize`. rclpy is imported only inside the node and the player, so this package
imports without ROS: logic.py (records -> poses, no ROS) and convert.py (messages <-> records)
are tested with fake messages, the node on real middleware by `make ros-test`.

Install: pip install 'fgloc[ros]' (rclpy and the message wheels from PyPI, no ROS install),
then `python -m fgloc.ros2.tf2_build` once (no tf2_msgs wheel exists; it generates TFMessage).
"""

__all__ = ["convert", "env", "logic", "node", "player", "tf2_build"]
