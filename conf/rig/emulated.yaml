# The hardware driver end to end with no hardware: a Python model of the SRDAC firmware on a
# pseudo-terminal (src/rig/emulated.py), whose DAC outputs drive the simulated robot; the camera
# stand-in renders it (size and scene from sim.camera / sim.scene; the camera: section is unused).
# Driver settings come from hardware.yaml and the robot from sim.yaml: one home for every value.
defaults:
  - hardware
  - sim@sim
  - _self_

kind: emulated
v_max: ${.sim.v_max}
settle_s: 0.0              # the sim's static solve is the settling

serial:
  port: null               # a new pseudo-terminal per rig
  boot_wait_s: 0.0         # the emulated board does not reset when the port opens
