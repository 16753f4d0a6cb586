# fg (--method fg) without the kidnap recovery that is on by default (MapGraph._hypotheses,
# _global_hypotheses, _probe, the shadow filter, the switch between tracked poses, the wait
# while a tracked pose elsewhere fits as well, the watch for poses that fit worse than usual or
# after a gap in the scans, the see-through score of the poses compared; `fgloc dump-config`
# lists the init.* settings):
# after a re-arm the graph waits for the particle filter to converge, or for the wide search
# around the dead-reckoned pose.
#
#   fgloc localize BAG --method fg --map MAP.yaml --config configs/fg_no_kidnap_recovery.yaml
#
# Simulated kidnappings (scripts/faults.py --kidnap-varied, office + apartment seeds 0-19):
# 77.5 % back within 15 s and 125 confident wrong poses in one twin-room trial, against the
# default's 100 % and none (benchmarks/kidnap.md).
graph:
  init:
    hypotheses: 0
    global_search_s: 0.0
    rival_check: false
    watch_s: 0.0
    see_through_weight: 0.0
    shadow_filter: false
    probe_m: 0.0
