# nav2 AMCL's default parameters with one change: the filter updates after 0.1 m / 0.1 rad of
# odometry (nav2's defaults: update_min_d 0.25 m, update_min_a 0.2 rad). Everything not set here
# is nav2's default (`fgloc dump-config --method mcl` lists them).
#
#   fgloc localize BAG --method mcl --map MAP.yaml --config configs/nav2_amcl_gates_0.1.yaml
#
# Why: with nav2's gates AMCL itself (fgloc's MCL and the real one, benchmarks/amcl_peer.md)
# stays near 0.08-0.10 m ATE and 60-85 % paper-style success on the simulated office runs;
# with these it reaches 0.027 m and 99.8 % (office loop seeds 0-4), at about 2.5x the filter
# updates. benchmarks/run.py runs it as `mcl-gates0.1`.
amcl:
  ros__parameters:
    update_min_d: 0.1
    update_min_a: 0.1
