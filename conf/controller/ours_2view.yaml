# Ours with a second camera: the side view's module silhouettes (its own module segmenter, the same
# canonical frames) as a 4th mask channel, so bending toward or away from the front camera is seen.
# An experiment with this variant turns the rig's side camera on for every variant (sim/emulated).
# The gain falls as in `ours`.
defaults:
  - ours
  - _self_

checkpoint: controller_ours_2view.pt
target_in_current_base: false  # measured no better with the side channel (N = 4, 5: 0.52 / 0.51 vs 0.49 / 0.47)
