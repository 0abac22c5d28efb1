# Visual perturbations (paper Fig. 6), 5 modules: dimmer light, an object in view, an affine transform
# of the feedback image. Targets come from the nominal scene; `nominal` is the reference.
# On rig=hardware each condition's `instructions` are shown and the run waits for Enter;
# scene.feedback_affine is applied to the camera image in software there.
defaults:
  - /controller@variants.ours: ours
  - /controller@variants.ours_backtrack: ours_backtrack
  - /controller@variants.paper: paper
  - _base
  - _self_

name: perturbation
title: Visual perturbations, 5 modules
module_counts: [5]
conditions:
  lighting:
    scene: {light_gain: 0.9}         # mean intensity about -9 % (paper: 137.65 -> 125.25)
    instructions: Dim the room light until the mean image intensity drops by about 9 %.
  obstacle:
    scene: {obstacle: {pos_mm: [300, 250, -600], size_mm: [70, 70, 180]}}   # behind the robot, right
    instructions: Place an object in the camera's view behind the robot, to its right.
  affine:
    scene: {feedback_affine: {tx_px: 15, ty_px: 25, rot_deg: 30, ref_width_px: 1920}}
    instructions: null
