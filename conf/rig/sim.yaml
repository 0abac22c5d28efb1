# Simulated rig (MuJoCo). Physical defaults calibrated to the paper's robot: ≈15° bend per module
# at 5 V on one muscle, ≈15 % shortening at 5 V on all three, ≈70° for five modules
# (`python -m src.rig.sim calibrate` prints the figures).
kind: sim
v_max: 5.0
settle_s: 0.0            # the static solve is the settling; no wall-clock wait

robot:
  module_length_mm: 175.0
  segments_per_module: 5   # rigid segments per module, each with hinge x, hinge y, slide z
  corner_radius_mm: 40.0   # muscle axis distance from the module axis
  muscle_radius_mm: 12.0   # McKibben + 5 mm silicone skin
  plate_radius_mm: 58.0    # triangular plate, centre to vertex
  plate_thickness_mm: 10.0
  module_mass_kg: 0.3
  k_bend_nm_per_rad: 32.0
  k_axial_n_per_m: 17000.0
  muscle_force_n: 600.0    # pull at 5 V and rest length; falls linearly to 0 at max contraction
  max_contraction: 0.2
  damping_bend: 0.6        # only the transient solver uses damping
  damping_axial: 300.0
  variability:             # seeded per-module manufacturing spread (relative std)
    seed: 0
    stiffness_rel_std: 0.03
    force_rel_std: 0.03

physics:
  solver: static           # static: solve the force balance; transient: time-step to rest
  gravity: true
  payload_kg: 0.0          # mass hung from the tip (the paper's payload test uses 0.5)
  transient_s: 4.0
  timestep_s: 0.0005

camera:
  width: 480               # portrait view that the 5-module robot fills most of
  height: 640
  distance_m: 2.2
  fovy_deg: 31.0
  center_below_base_m: 0.47   # the camera looks at this height below the base plate
  side_view: false         # also render a side camera at 90° (depth bending is hard to see frontally)

scene:
  light_gain: 1.0          # scales every light; mean intensity ≈138 at 1.0 (paper: 137.65), 0.9 dims it
                           # like the paper's perturbation (125.25)
  obstacle: null           # e.g. {pos_mm: [260, -150, -520], size_mm: [60, 60, 150]}
  feedback_affine: null    # e.g. {tx_px: 15, ty_px: 25, rot_deg: 30, ref_width_px: 1920}
  noise_std: 0.0078        # Gaussian sensor noise, fraction of full scale (≈2/255)
  noise_seed: 0
