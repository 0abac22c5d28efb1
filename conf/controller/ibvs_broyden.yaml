# The baseline a lab would otherwise use: model-free image-based visual servoing on mask features
# (per module and muscle: image centroid x, y and sqrt(area), px) with a Jacobian estimated online:
# one finite-difference probe per muscle at the start, then a Broyden rank-one update every step.
kind: ibvs
perception: learned        # the same perception as the paper's controller
gain: 0.5                  # lambda in dv = -lambda (J^T J + mu I)^-1 J^T (s - s*)
probe_v: 2.0               # probe size per muscle (downward where +probe_v would pass V_max)
damping: 1.0               # mu, px^2 per V^2: keeps the step finite where J is poorly conditioned
max_step_v: 1.5            # largest change of one muscle's voltage in one step
