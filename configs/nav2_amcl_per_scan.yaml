# nav2 AMCL's default parameters with one change: the filter updates on every scan
# (update_min_d = update_min_a = 0; nav2's defaults are 0.25 m / 0.2 rad). Everything not set
# here is nav2's default (`fgloc dump-config --method mcl` lists them). MCL's best accuracy, at
# a filter update per scan; benchmarks/harsh.py runs it as `mcl-perscan`.
#
#   fgloc localize BAG --method mcl --map MAP.yaml --config configs/nav2_amcl_per_scan.yaml
amcl:
  ros__parameters:
    update_min_d: 0.0
    update_min_a: 0.0
