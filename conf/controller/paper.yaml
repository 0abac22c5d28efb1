# The paper's controller (SPEC §4): learned perception, the voltage predictor trained on the
# augmented single-module masks, and the reconstructor for a module's one missing mask channel.
kind: learned              # learned: the voltage predictor; ibvs: the model-free baseline
checkpoint: controller_paper.pt   # under models_dir
perception: learned        # learned: the two segmenters; oracle: the sim's ground-truth masks
reconstruct: true          # fill a module's single missing channel with the reconstructor below
reconstructor: reconstructor.pt   # under models_dir; trained on masks in the predictor's frame
gain: null                 # K in v <- clip(v + K (v_hat - v), 0, V_max); null: the checkpoint's (0.5)
null_step_weight: 0.0      # w in v_hat - w (v_hat at target = current masks - v): 0 = the network's v_hat as is
