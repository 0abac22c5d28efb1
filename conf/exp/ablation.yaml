# Augmentation ablation (paper Fig. 5c): final error with and without the rotation/translation
# augmentation of the single-module training masks, N = 1..5.
defaults:
  - /controller@variants.paper: paper
  - /controller@variants.paper_noaug: paper_noaug
  - _base
  - _self_

name: ablation
title: Augmentation ablation
