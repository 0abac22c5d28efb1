# Ours with two views and the same closed loop: the side view's silhouette is a feature channel too, so the
# servo sees, and corrects, bends in depth as well.
defaults:
  - ours_2view
  - servo: secant
  - _self_
