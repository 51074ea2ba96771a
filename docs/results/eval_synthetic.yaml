# exo-daemon eval --config for docs/results/synthetic: the packaged default (the paper's parameters)
# with the int8 net rebuilt every 10 Adam updates instead of every 2 (97.0 % against 99.25 % int8/float
# agreement: docs/results/selection.md, "The int8 rebuild interval"): every 2 costs ~6 ms of CPU a tick
# for the three nets, which on this shared 2-core machine would not have let the 150k-tick run finish in
# the time there was.
learner:
  requantize_every: 10
