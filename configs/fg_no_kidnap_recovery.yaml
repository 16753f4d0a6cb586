# fg (--method fg) with the kidnap recovery reduced to one candidate: no whole-map search, a
# single candidate pose (the particle filter's best cluster, or the pose held before the loss),
# no doubt after a gap in the scans, and no see-through evidence in the scan likelihood
# (`fgloc dump-config --method fg` lists the graph.recovery settings).
#
#   fgloc localize BAG --method fg --map MAP.yaml --config configs/fg_no_kidnap_recovery.yaml
graph:
  recovery:
    hypotheses: 1
    search_s: 0.0
    gap_s: 0.0
    p_through: 0.05
