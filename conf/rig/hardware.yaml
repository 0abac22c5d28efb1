# The physical rig (SPEC §2): Arduino Mega 2560 running firmware/srdac, two LTC1660 DACs, one
# SMC ITV0050 regulator per muscle (0-5 V -> 0-500 kPa), a Logitech C920 webcam.
# Wiring, flashing, calibration and troubleshooting: docs/hardware.md.
kind: hardware
v_max: 5.0                 # regulator command range; volts are clipped to [0, v_max] before anything else

settle:
  control_s: 5.0           # closed-loop control runs at 0.2 Hz
  capture_s: 1.0           # data capture: about 1 s per sample
settle_s: ${.settle.control_s}   # what rig.settle() waits; data capture sets rig.settle_s='${rig.settle.capture_s}'

serial:
  port: /dev/ttyACM0       # Windows: COM3 etc.; macOS: /dev/cu.usbmodem*
  baudrate: 115200         # must match BAUD in firmware/srdac/srdac.ino
  boot_wait_s: 2.5         # opening the port resets the Mega; wait (at most this long) for its boot line
  reply_timeout_s: 0.3     # per request; a frame takes about 8 ms each way at 115200 baud
  retries: 2               # then the driver vents and raises

firmware:
  watchdog_ms: 3000        # the device zeroes every output after this long without a valid request
  keepalive_s: 0.5         # read-backs while settling; must stay well under watchdog_ms

dac:
  vref_v: 5.0              # voltage on the LTC1660 REF pins: output = vref_v * code / 1024

# DAC output (0-7: DAC 0 outputs A-H, 8-15: DAC 1 outputs A-H) of each muscle:
# one row per module from the base, columns left / center / right as the camera sees them.
channel_map:
  - [0, 1, 2]
  - [3, 4, 5]
  - [6, 7, 8]
  - [9, 10, 11]
  - [12, 13, 14]

# Measured output volts at a few codes, per DAC output (see docs/hardware.md, Calibration), e.g.
#   calibration: {4: {codes: [0, 512, 1023], volts: [0.004, 2.497, 4.989]}}
# Outputs not listed use the ideal transfer above.
calibration: null

camera:
  device: 0                # OpenCV index (/dev/video0) or a device path
  width: 1920
  height: 1080
  fourcc: MJPG             # the C920 gives 1080p at 30 fps only as MJPG
  backend: any             # any, v4l2, dshow, msmf or avfoundation
  flush_frames: 5          # frames dropped after settling so the image is fresh (the driver queues 4)
  require_size: true       # fail when the camera cannot deliver width x height
