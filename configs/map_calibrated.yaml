# fgloc map with the uniqueness check calibrated against the cost's own curvature and diagonal
# keyframe scan factors (fgloc/maps/config.py, benchmarks/mapping.md "what cost intel"): lower
# error where the scan matches are well constrained (cluttered buildings); where the wheels are
# better than the front end's generic odometry model the local error can rise above the
# odometry's, which is why it is not the default.
#
#   fgloc map BAG --out MAP.yaml --config configs/map_calibrated.yaml
map:
  unique_calibrated: true
  scan_factor: diagonal
