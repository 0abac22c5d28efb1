# The baseline a lab would otherwise use (model-free IBVS with a Broyden-estimated Jacobian) beside
# the paper's controller: same targets, same rig, same number of control steps (`ours` on the same
# targets: the structural experiment; the summary puts them side by side). The baseline also
# spends 3N probe captures before its first step (reported).
defaults:
  - /controller@variants.paper: paper
  - /controller@variants.ibvs_broyden: ibvs_broyden
  - _base
  - _self_

name: baseline
title: Baseline, IBVS with a Broyden Jacobian
