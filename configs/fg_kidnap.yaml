# fg (--method fg) with the kidnap recovery turned on (MapGraph._hypotheses, _probe, the shadow
# filter; `fgloc dump-config` lists the init.* settings): after a re-arm the particle filter's
# heaviest clusters are each checked by a scan match; one that fits as before the loss, alone,
# for 1 s is handed over; poses that fit about as well are tracked through the probation (the
# filter keeps running, a 3 m search around the pose every 2 s adds more), the status says
# "ambiguous" while one fits as well, and one that fits clearly better takes over.
#
#   fgloc localize BAG --method fg --map MAP.yaml --config configs/fg_kidnap.yaml
#
# Simulated kidnappings (benchmarks/kidnap.md): office 19 of 20 randomised trials back within
# 15 s with no confident wrong pose (default: 13 of 20, 125 confident wrong poses in one trial).
# Not the default: on the real fr079 log, where fg loses track many times near the true pose,
# the relations error swings between 0.2 and 3.3 m with any change of the recovery settings
# (0.8-1.1 m with this file), and from a global start the fault suite's kidnapping took 48 s
# with the probe and the shadow filter (10.6 s without).
graph:
  init:
    hypotheses: 5
    shadow_filter: true
    probe_m: 3.0
