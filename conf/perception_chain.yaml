# The learned perception chain's settings. The pipeline's stages read this file (dvc.yaml tracks it as their
# params) and every experiment composes it (conf/config.yaml), so training and control cut and keep modules alike.
perception_chain:
  patches:                   # module extractor: how a module box becomes a patch
    size: 96                 # px; a module is ≈90 px tall in the default 480x640 view
    margin: 0.15             # square window = longest box side x (1 + 2 x margin)
    feather: 0.12            # border blend ramp, fraction of the patch side
  module_score_thresh: 0.7   # module detections kept (real modules score >= 0.97; stray half-module
                             # proposals on strongly bent chains 0.5-0.65)
  module_fill_floor: 0.5     # with the robot's module count known (control), proposals down to this fill the count
                             # when fewer pass the threshold (a far, bent module scored 0.66); never displace one
  module_chain_floor: 0.05   # and proposals down to this fill the rest where the chain must go on: touching a module
                             # found, not a copy or part of one (a tip module turned away scores low); null: off
  side_module_score_floor: 0.2  # the side camera (ours_2view): the front view sets the count; the side view keeps
                                # its best that many down to this score (far modules of depth-bent chains 0.23-0.74)
