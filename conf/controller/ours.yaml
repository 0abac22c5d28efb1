# Ours: the paper's network in canonical module frames (level base, fixed scale, neighbours
# suppressed), trained on near + random pairs to predict the voltage change; gain K (0.7) from the
# checkpoint. The checkpoint's meta carries the frame, so the controller draws the masks the same way.
defaults:
  - paper
  - _self_

checkpoint: controller_ours.pt
reconstructor: reconstructor_ours.pt   # trained on the canonical-frame masks (the paper's is for box patches)
target_in_current_base: true   # each step, turn module n's target patch onto the current base line, so module n
                               # makes up for the orientation error above it (docs/experiments.md, `ours`)
null_step_weight: 0.5          # subtract half the network's step toward the current masks themselves: half the
                               # chain context's bias removed (1 = all: unstable in depth; docs/decisions.md)
gain_decay_steps: 8            # K_t = K / (1 + t / 8): 0.70 at step 1, 0.37 at step 8; the last steps average the
                               # sensor noise out instead of chattering on it (repeatability std 0.059 -> 0.012;
                               # docs/decisions.md "A falling gain")
