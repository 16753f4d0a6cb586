# fg with redescending match weights and 400 match points (docs/odometry.md; benchmarks/harsh.md):
# the moved-furniture fix. Not the default: it fails the kidnap test named in graph/config.py.
graph:
  match:
    redescend_m: 0.08
    redescend_per_m: 0.04
    max_points: 400
