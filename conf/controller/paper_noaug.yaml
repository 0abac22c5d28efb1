# The augmentation ablation: the same network trained on the masks without rotations/translations.
defaults:
  - paper
  - _self_

checkpoint: controller_paper_noaug.pt
