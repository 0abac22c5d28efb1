"""The physical rig: the SRDAC firmware (Arduino Mega 2560 + two LTC1660 DACs) over USB serial,
driving one pressure regulator per muscle, and an OpenCV camera. `rig=hardware` (conf/rig/hardware.yaml).

Safety, on top of what `src.rig.base` already does (validate, clip, vent on every exit path):
  - volts become DAC codes only after a second finiteness check and clip, through a per-output
    calibration table, and never above the code for `v_max`;
  - every request is checksummed and acknowledged with the codes the device applied; a request is
    retried, and when it still fails the driver sends a vent and raises (never continues silently);
  - the firmware zeroes every output when the host goes quiet for `firmware.watchdog_ms`, and the
    driver sends read-backs while it settles so a deliberate wait never trips it;
  - the camera opens (and delivers a frame) before the serial port is touched.

Bring-up and calibration tools (docs/hardware.md):
    python -m src.rig.hardware info                       # identify the firmware, vent
    python -m src.rig.hardware snapshot OUT.png           # one fresh camera frame
    python -m src.rig.hardware hold OUTPUT CODE [--seconds 30]     # a raw code on one DAC output
    python -m src.rig.hardware pulse MODULE MUSCLE VOLTS [--seconds 5] [--out OUT.png]
All take --rig (hardware, emulated) and --set KEY=VALUE (repeatable) before the command.
"""

# The driver's other rooms: hardware_config (channel map, calibration), hardware_link (the serial
# link) and hardware_cli (the tools above, which `main` below runs; this docstring is their --help).

from __future__ import annotations

import atexit
import logging
import sys
import time
from typing import NoReturn

import numpy as np

from src.core.labels import MUSCLES
from src.rig import protocol as P
from src.rig.base import Frame, Rig, RigError
from src.rig.camera import CameraError, FrameSource, OpenCVCamera
from src.rig.hardware_config import Calibration, channel_map
from src.rig.hardware_link import LinkError, SerialLink

log = logging.getLogger(__name__)


class HardwareRig(Rig):
    """The real robot. `rig_cfg` is the composed conf/rig/hardware.yaml (or emulated.yaml)."""

    def __init__(self, rig_cfg: dict, n_modules: int, *, camera: FrameSource | None = None,
                 port: str | None = None) -> None:
        super().__init__(n_modules, float(rig_cfg["v_max"]), rig_cfg.get("frames_per_capture", 1))
        self.cfg = rig_cfg
        self.channels = channel_map(rig_cfg["channel_map"], self.n_modules)
        self.calibration = Calibration.from_config(rig_cfg["dac"], rig_cfg.get("calibration"))
        self.settle_s = float(rig_cfg["settle_s"])
        fw = rig_cfg["firmware"]
        self.keepalive_s = float(fw["keepalive_s"])
        if not 0 < self.keepalive_s * 1000.0 < int(fw["watchdog_ms"]) / 2:
            raise RigError(f"firmware.keepalive_s ({self.keepalive_s}) must be under half of "
                           f"firmware.watchdog_ms ({fw['watchdog_ms']})")
        self._expected = [0] * P.N_CHANNELS  # codes the outputs should hold now
        self._trips_at_send = 0               # link.watchdog_trips when they were sent
        self._fault = ""
        # The camera first: a missing camera must fail before the serial port (or any pressure) is touched.
        self.camera: FrameSource = (camera if camera is not None
                                    else OpenCVCamera.from_config(rig_cfg["camera"]))
        try:
            self.link = SerialLink.from_config(rig_cfg, port)
            self.link.open()
        except BaseException:
            self.camera.close()
            raise
        atexit.register(self._vent_at_exit)  # for scripts that never close the rig

    # --- volts -> codes -----------------------------------------------------------------------
    def codes_for(self, volts: np.ndarray) -> list[int]:
        """The 16 DAC codes for (n_modules, 3) volts; unused outputs stay 0."""
        v = np.asarray(volts, dtype=float).reshape(self.n_modules, 3)
        bad = np.argwhere(~np.isfinite(v))
        if len(bad):
            m, c = bad[0]
            raise RigError(f"non-finite voltage {v[m, c]!r} for module {m + 1} muscle {MUSCLES[c]} "
                           f"reached the hardware driver; nothing sent")
        v = np.clip(v, 0.0, self.v_max)
        codes = [0] * P.N_CHANNELS
        for m in range(self.n_modules):
            for c in range(3):
                ch = int(self.channels[m, c])
                codes[ch] = self.calibration.to_code(ch, v[m, c])
        return codes

    def volts_for(self, codes: list[int]) -> np.ndarray:
        """(n_modules, 3) volts that `codes` put on the muscles, by the calibration."""
        return np.array([[self.calibration.to_volts(int(ch), codes[int(ch)]) for ch in row]
                         for row in self.channels])

    # --- Rig --------------------------------------------------------------------------------
    def _send(self, volts: np.ndarray) -> None:
        codes = self.codes_for(volts)
        if not self.link.is_open:  # closed: vented on the way out, and nothing can be sent now
            if any(codes):
                raise RigError(f"serial port {self.link.port!r}: the rig is closed")
            return
        if self._fault:
            if not any(codes):
                self.link.vent_best_effort()
                self._expected = codes
                return
            raise RigError(f"serial port {self.link.port!r}: refusing to pressurize after an earlier link "
                           f"failure ({self._fault}); close the rig and open it again")
        try:
            if any(codes):
                self.link.set_codes(codes)
            else:
                self.link.vent()
        except LinkError as e:
            self._fail(e)
        self._expected = codes
        self._trips_at_send = self.link.watchdog_trips

    def _fail(self, err: LinkError) -> NoReturn:
        """Vent, remember the failure, raise: what every link failure comes to."""
        self._fault = str(err)
        acked = self.link.vent_best_effort()
        self._expected = [0] * P.N_CHANNELS
        self.volts = np.zeros((self.n_modules, 3))
        ack = "acknowledged" if acked else "NOT acknowledged"
        raise RigError(f"{err}; sent a vent to every output ({ack})") from err

    def _check_outputs(self, when: str) -> None:
        """Read the outputs back; raise (vented) unless they still hold what was commanded."""
        if self._fault:
            raise RigError(f"serial port {self.link.port!r}: link failed earlier ({self._fault})")
        try:
            codes = self.link.read_codes()
        except LinkError as e:
            self._fail(e)
        if codes != self._expected:
            tripped = self.link.watchdog_trips > self._trips_at_send and not any(codes)
            cause = ("the device watchdog zeroed them" if tripped
                     else "the device does not hold the commanded codes")
            self._fail(LinkError(f"serial port {self.link.port!r}: outputs {codes} {when}, commanded "
                                 f"{self._expected}: {cause} (watchdog {self.link.watchdog_ms} ms)"))

    def settle(self) -> None:
        """Wait `settle_s`, reading the outputs back every `keepalive_s` (which also feeds the watchdog)."""
        deadline = time.monotonic() + self.settle_s
        while True:
            self._check_outputs("while settling")
            left = deadline - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(self.keepalive_s, left))

    def capture(self) -> Frame:
        try:
            frame = self.camera.capture(self.volts.copy(), self.frames_per_capture)
        except CameraError:
            self.vent()
            raise
        self._check_outputs("after the capture")  # the image shows the commanded pressures
        return frame

    def _close(self) -> None:
        atexit.unregister(self._vent_at_exit)
        try:
            self.link.close()
        finally:
            self.camera.close()

    def _vent_at_exit(self) -> None:
        if self.link.is_open:
            log.warning("%s: rig still open at interpreter exit; venting", self.link.port)
            try:
                self.close()
            except Exception as e:  # exit must go on; the firmware watchdog is the last resort
                log.error("vent at exit failed: %s", e)


def make_hardware_rig(rig_cfg: dict, n_modules: int) -> Rig:
    """`make_rig` for kind `hardware` (the real robot) and `emulated` (the same driver, no robot)."""
    kind = rig_cfg.get("kind")
    if kind == "hardware":
        return HardwareRig(rig_cfg, n_modules)
    if kind == "emulated":
        from src.rig.emulated import EmulatedRig

        return EmulatedRig(rig_cfg, n_modules)
    raise ValueError(f"rig config: kind {kind!r} is not a hardware rig (expected hardware or emulated)")


def main(argv: list[str] | None = None) -> int:
    """The bring-up tools (src.rig.hardware_cli); here so that `python -m src.rig.hardware` stays the command."""
    from src.rig.hardware_cli import main as cli_main

    return cli_main(argv)


if __name__ == "__main__":
    sys.exit(main())
