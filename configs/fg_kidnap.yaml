# fg (--method fg) with the kidnap recovery turned on (MapGraph._hypotheses, _probe, the shadow
# filter; `fgloc dump-config` lists the init.* settings): after a re-arm the particle filter's
# heaviest clusters are each checked by a scan match; one that fits as before the loss, alone,
# for 1 s is handed over; poses that fit about as well are tracked through the probation (the
# filter keeps running, a 3 m search around the pose every 2 s adds more), the status says
# "ambiguous" while one fits as well, and one that fits clearly better takes over.
#
#   fgloc localize BAG --method fg --map MAP.yaml --config configs/fg_kidnap.yaml
#
# Simulated kidnappings (benchmarks/kidnap.md): 95 % of the randomised office + apartment trials
# back within 15 s (default: 77.5 %); office with no confident wrong pose (default: 125 in a twin
# room), apartment 64 in one trial (a switch to a pose 3 m away). Not the default: with 30 % of
# the beams blocked (people walking) it switches to wrong poses (fault suite ATE 0.755 m, default
# 0.008 m), and from a global start the fault suite's kidnapping took 34 s (default 12.1 s).
graph:
  init:
    hypotheses: 5
    shadow_filter: true
    probe_m: 3.0
