# fg (--method fg) with the kidnap recovery of MapGraph._hypotheses turned on: after a re-arm
# the particle filter's heaviest clusters are each checked by a scan match; one that fits as
# before the loss, alone, for 1 s is handed over; the others are tracked through the probation
# and take over if they fit clearly better (fgloc dump-config lists the init.* settings).
#
#   fgloc localize BAG --method fg --map MAP.yaml --config configs/fg_kidnap.yaml
#
# Simulated kidnappings (scripts/faults.py --kidnap-varied ...): office 19 of 20 randomised
# trials back within 15 s, 0 confident wrong poses (default: 13, 125). Not the default because
# on the real fr079 log, where fg loses track 4-8 times near the true pose, it made the
# relations error worse (0.8-3.3 m against 0.20 m).
graph:
  init:
    hypotheses: 5
