# fg (--method fg) with lidar odometry off the map (graph/lidar_odom.py, docs/fg_recovery.md
# "Off the map"): scans that do not match the map are registered on the last few scans and
# carry the pose ("degraded: off the map"); scan points in unknown space are left out of the
# map match.
#
#   fgloc localize BAG --method fg --map MAP.yaml --config configs/fg_offmap.yaml
graph:
  lidar_odom:
    enabled: true
