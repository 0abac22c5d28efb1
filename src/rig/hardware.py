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

from __future__ import annotations

import argparse
import atexit
import json
import logging
import signal
import sys
import time
from typing import NoReturn

import numpy as np
import serial

from src.core.labels import MUSCLES
from src.data.atomic import WriteError, require_folder, write_image
from src.rig import protocol as P
from src.rig.base import Frame, Rig, RigError, raise_on_sigterm
from src.rig.camera import CameraError, FrameSource, OpenCVCamera

log = logging.getLogger(__name__)


class LinkError(RigError):
    """The device did not answer a request correctly (after retries), or refused it."""


# --- configuration helpers ------------------------------------------------------------------------
def channel_map(rows: list, n_modules: int) -> np.ndarray:
    """(n_modules, 3) DAC output (0..15) of each muscle, from the config's `channel_map` rows."""
    table = np.asarray(rows, dtype=object)
    if table.ndim != 2 or table.shape[1] != 3 or table.shape[0] < n_modules:
        raise RigError(f"channel_map: need at least {n_modules} rows of 3 outputs "
                       f"({'/'.join(MUSCLES)}), got {rows!r}")
    out = np.zeros((n_modules, 3), dtype=int)
    for m in range(n_modules):
        for c in range(3):
            ch = table[m, c]
            if isinstance(ch, bool) or not isinstance(ch, int) or not 0 <= ch < P.N_CHANNELS:
                raise RigError(f"channel_map: module {m + 1} {MUSCLES[c]} -> {ch!r}; "
                               f"expected a DAC output 0..{P.N_CHANNELS - 1}")
            out[m, c] = ch
    used = out.ravel().tolist()
    dupes = sorted({ch for ch in used if used.count(ch) > 1})
    if dupes:
        raise RigError(f"channel_map: DAC outputs {dupes} are assigned to more than one muscle")
    return out


class Calibration:
    """Volts <-> DAC codes per output: piecewise linear through measured (code, volts) points.

    Outputs without a table use the ideal LTC1660 transfer, volts = vref * code / 1024.
    """

    def __init__(self, vref_v: float, tables: dict[int, tuple[list[int], list[float]]] | None = None) -> None:
        if not 0 < float(vref_v) <= 5.5:
            raise RigError(f"dac.vref_v: {vref_v!r} is outside the LTC1660's 0..5.5 V")
        self.vref_v = float(vref_v)
        ideal = (np.array([0.0, P.CODE_MAX]), np.array([0.0, self.vref_v * P.CODE_MAX / (P.CODE_MAX + 1)]))
        self._tables = [ideal] * P.N_CHANNELS
        for ch, (codes, volts) in (tables or {}).items():
            ch = int(ch)
            if not 0 <= ch < P.N_CHANNELS:
                raise RigError(f"calibration: output {ch} is not a DAC output 0..{P.N_CHANNELS - 1}")
            c, v = np.asarray(codes, dtype=float), np.asarray(volts, dtype=float)
            if c.shape != v.shape or c.ndim != 1 or len(c) < 2:
                raise RigError(f"calibration: output {ch} needs codes and volts lists of equal length >= 2")
            if not (np.all(np.diff(c) > 0) and np.all(np.diff(v) > 0)):
                raise RigError(f"calibration: output {ch}: codes and volts must both increase strictly")
            if c[0] < 0 or c[-1] > P.CODE_MAX or not np.all(np.isfinite(v)):
                raise RigError(f"calibration: output {ch}: codes outside 0..{P.CODE_MAX} or non-finite volts")
            self._tables[ch] = (c, v)

    @classmethod
    def from_config(cls, dac_cfg: dict, calibration_cfg: dict | None) -> Calibration:
        tables = {int(ch): (t["codes"], t["volts"]) for ch, t in (calibration_cfg or {}).items()}
        return cls(dac_cfg["vref_v"], tables)

    def to_code(self, channel: int, volts: float) -> int:
        codes, table_volts = self._tables[channel]
        return int(np.clip(np.rint(np.interp(volts, table_volts, codes)), 0, P.CODE_MAX))

    def to_volts(self, channel: int, code: int) -> float:
        codes, table_volts = self._tables[channel]
        return float(np.interp(code, codes, table_volts))


# --- the serial link ------------------------------------------------------------------------------
class SerialLink:
    """Request/acknowledge exchanges with the SRDAC firmware on one serial port."""

    def __init__(self, port: str, baudrate: int = 115200, *, reply_timeout_s: float = 0.3, retries: int = 2,
                 boot_wait_s: float = 2.5, watchdog_ms: int = P.WATCHDOG_DEFAULT_MS,
                 opener=serial.Serial) -> None:
        if not P.WATCHDOG_MIN_MS <= int(watchdog_ms) <= P.WATCHDOG_MAX_MS:
            raise RigError(f"firmware.watchdog_ms: {watchdog_ms} outside "
                           f"{P.WATCHDOG_MIN_MS}..{P.WATCHDOG_MAX_MS}")
        self.port = str(port)
        self.baudrate = int(baudrate)
        self.reply_timeout_s = float(reply_timeout_s)
        self.retries = int(retries)
        self.boot_wait_s = float(boot_wait_s)
        self.watchdog_ms = int(watchdog_ms)
        self._opener = opener
        self._ser: serial.Serial | None = None
        self._seq = P.SEQ_MAX  # the first request uses 0
        self.identity: dict = {}
        self.watchdog_trips = 0  # "- WD" lines seen: the device zeroed the outputs on its own
        self._opening = False

    @classmethod
    def from_config(cls, rig_cfg: dict, port: str | None = None) -> SerialLink:
        """From the `serial:` and `firmware:` sections of a hardware rig config."""
        ser, fw = rig_cfg["serial"], rig_cfg["firmware"]
        return cls(port or ser["port"], ser["baudrate"], reply_timeout_s=ser["reply_timeout_s"],
                   retries=ser["retries"], boot_wait_s=ser["boot_wait_s"], watchdog_ms=fw["watchdog_ms"])

    @property
    def is_open(self) -> bool:
        return self._ser is not None

    def open(self) -> dict:
        """Open the port, wait out the Mega's reset, check the firmware, set the watchdog, vent."""
        try:
            self._ser = self._opener(port=self.port, baudrate=self.baudrate, timeout=self.reply_timeout_s,
                                     write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as e:
            raise LinkError(f"serial port {self.port!r}: cannot open ({e}); is the Mega plugged in and is "
                            f"rig.serial.port right (ls /dev/ttyACM* /dev/ttyUSB*)?") from None
        self._opening = True
        try:
            self._wait_for_boot()
            reply = self.request("I")
            self.identity = self._check_identity(reply)
            reply = self.request("W", [self.watchdog_ms])
            if reply.values != (str(self.watchdog_ms),):
                raise LinkError(f"serial port {self.port!r}: watchdog set to {self.watchdog_ms} ms, "
                                f"device answered {reply.raw!r}")
            self.vent()
        except BaseException:
            self.close()
            raise
        finally:
            self._opening = False
        return self.identity

    def _wait_for_boot(self) -> None:
        # Opening the port resets the Mega (DTR); its bootloader must not see our bytes. Wait for
        # the firmware's boot line, or boot_wait_s where the board does not reset (or is emulated).
        deadline = time.monotonic() + self.boot_wait_s
        while (left := deadline - time.monotonic()) > 0:
            line = self._read_line(left)
            if line is None:
                break
            try:
                if P.parse_reply(line).kind == "BOOT":
                    break
            except P.ProtocolError:
                continue  # bootloader noise
        self._ser.reset_input_buffer()

    def _check_identity(self, reply: P.Reply) -> dict:
        values = reply.values
        where = f"serial port {self.port!r}"
        if len(values) != 4 or values[0] != P.NAME:
            raise LinkError(f"{where}: not SRDAC firmware (identify answered {reply.raw!r}); flash "
                            f"firmware/srdac (docs/hardware.md)")
        name, version, channels, watchdog = values
        major = version.split(".")[0]
        if not major.isdigit() or int(major) != P.PROTOCOL_MAJOR:
            raise LinkError(f"{where}: firmware version {version} speaks another protocol than this driver "
                            f"(needs {P.PROTOCOL_MAJOR}.x); reflash firmware/srdac")
        if channels != str(P.N_CHANNELS):
            raise LinkError(f"{where}: firmware reports {channels} outputs, expected {P.N_CHANNELS}")
        log.info("%s: %s firmware %s, %s outputs, watchdog %s ms",
                 self.port, name, version, channels, watchdog)
        return {"name": name, "version": version, "channels": int(channels), "watchdog_ms": int(watchdog)}

    # --- exchanges ----------------------------------------------------------------------------
    def _read_line(self, timeout_s: float) -> bytes | None:
        """One line, or None when no complete line arrives within `timeout_s`."""
        self._ser.timeout = max(timeout_s, 0.0)
        line = self._ser.read_until(b"\n")
        return line if line.endswith(b"\n") else None

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) % (P.SEQ_MAX + 1)
        return self._seq

    def request(self, cmd: str, args: list[int] | tuple[int, ...] = (), *, retries: int | None = None,
                prefix: bytes = b"") -> P.Reply:
        """Send `cmd` and return its OK reply; retry on timeouts and corrupted frames, then raise."""
        if self._ser is None:
            raise LinkError(f"serial port {self.port!r}: not open")
        attempts = 1 + (self.retries if retries is None else retries)
        problem = ""
        for attempt in range(attempts):
            seq = self._next_seq()
            wire = prefix + P.encode_request(seq, cmd, args)
            if attempt:
                log.warning("%s: retrying %s (%s)", self.port, cmd, problem)
                self._ser.reset_input_buffer()
            try:
                self._ser.write(wire)
                self._ser.flush()
                result = self._await_reply(seq, cmd)
            except (serial.SerialException, OSError) as e:
                raise LinkError(f"serial port {self.port!r}: {e} during {cmd}") from None
            if isinstance(result, P.Reply):
                return result
            problem = result
        raise LinkError(f"serial port {self.port!r}: request {wire.strip()!r} failed {attempts} times; "
                        f"last: {problem}")

    def _await_reply(self, seq: int, cmd: str) -> P.Reply | str:
        """The OK reply to `seq`, or a description of why the exchange should be retried."""
        deadline = time.monotonic() + self.reply_timeout_s
        while (left := deadline - time.monotonic()) > 0:
            line = self._read_line(left)
            if line is None:
                break
            try:
                reply = P.parse_reply(line)
            except P.ProtocolError as e:
                return f"corrupted reply: {e}"
            if reply.kind == "WD":
                self.watchdog_trips += 1
                log.warning("%s: device watchdog zeroed all outputs (host silent > %d ms)",
                            self.port, self.watchdog_ms)
                continue
            if reply.kind == "BOOT":
                if self._opening:  # some USB bridges reset the board twice on open; retries cover it
                    log.info("%s: device (re)booted during open", self.port)
                    continue
                raise LinkError(f"serial port {self.port!r}: the device restarted (power, cable or "
                                f"firmware crash); all outputs are at 0")
            if reply.seq is None:  # ERR about a frame the device could not trust: ours was garbled
                return f"device could not read the request ({reply.values[0]})"
            if reply.seq != seq:
                log.debug("%s: dropping stale reply %r", self.port, reply.raw)
                continue
            if reply.kind == "ERR":
                raise LinkError(f"serial port {self.port!r}: device rejected {cmd} ({reply.values[0]}): "
                                f"{reply.raw!r}")
            if reply.cmd != cmd:
                return f"reply {reply.raw!r} answers {reply.cmd}, not {cmd}"
            return reply
        return f"no reply within {self.reply_timeout_s:g} s"

    def set_codes(self, codes: list[int]) -> None:
        """Put 16 codes on the outputs and check the acknowledgement carries exactly them."""
        if len(codes) != P.N_CHANNELS or any(not 0 <= c <= P.CODE_MAX for c in codes):
            raise LinkError(f"serial port {self.port!r}: refusing to send codes {codes!r}")
        applied = self.request("A", codes).codes
        if applied != list(codes):
            raise LinkError(f"serial port {self.port!r}: device applied {applied}, requested {list(codes)}")

    def set_one(self, channel: int, code: int) -> list[int]:
        """One output to `code`; returns all 16 codes as acknowledged."""
        applied = self.request("S", [channel, code]).codes
        if applied[channel] != code:
            raise LinkError(f"serial port {self.port!r}: output {channel} acknowledged {applied[channel]}, "
                            f"requested {code}")
        return applied

    def read_codes(self) -> list[int]:
        return self.request("R").codes

    def vent(self) -> None:
        # The leading line end ends any frame a Ctrl-C cut short, so it cannot swallow the vent.
        applied = self.request("V", prefix=b"\n").codes
        if any(applied):
            raise LinkError(f"serial port {self.port!r}: vent acknowledged with non-zero codes {applied}")

    def vent_best_effort(self) -> bool:
        """Send a vent without raising (after a failure); True when it was acknowledged."""
        if self._ser is None:
            return False
        try:
            self.request("V", prefix=b"\n", retries=1)
            return True
        except RigError as e:
            log.error("%s: vent not acknowledged (%s); the firmware watchdog zeroes the outputs "
                      "within %d ms", self.port, e, self.watchdog_ms)
            return False

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            finally:
                self._ser = None


# --- the rig --------------------------------------------------------------------------------------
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


# --- bring-up tools -------------------------------------------------------------------------------
def _open_link(cfg: dict, port: str | None) -> tuple[SerialLink, object | None]:
    """An open link to the configured port, or to a fresh emulated device for `rig=emulated`."""
    device = None
    if cfg["kind"] == "emulated" and port is None:
        from src.rig.emulated import EmulatedDevice

        device = EmulatedDevice()
        port = device.port
    link = SerialLink.from_config(cfg, port)
    try:
        link.open()
    except BaseException:
        if device is not None:
            device.close()
        raise
    return link, device


def _hold(cfg: dict, link: SerialLink, channel: int, code: int, seconds: float) -> dict:
    """`code` on one output for `seconds` (read-backs keep the watchdog fed), then vent."""
    calibration = Calibration.from_config(cfg["dac"], cfg.get("calibration"))
    try:
        link.set_one(channel, code)
        print(f"output {channel}: code {code}, expected {calibration.to_volts(channel, code):.4f} V "
              f"for {seconds:g} s (Ctrl-C vents)", flush=True)
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            time.sleep(min(float(cfg["firmware"]["keepalive_s"]), left))
            if link.read_codes()[channel] != code:
                raise LinkError(f"serial port {link.port!r}: output {channel} no longer holds code {code}")
    finally:
        link.vent()
    return {"output": channel, "code": code, "expected_volts": calibration.to_volts(channel, code)}


def main(argv: list[str] | None = None) -> int:
    from src.config import load_rig_config

    ap = argparse.ArgumentParser(prog="python -m src.rig.hardware", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", default="hardware", help="config under conf/rig/ (hardware or emulated)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override of the rig config, e.g. serial.port=/dev/ttyACM1 (repeatable)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("info", help="identify the firmware, set the watchdog, vent")
    sp = sub.add_parser("snapshot", help="save one fresh camera frame")
    sp.add_argument("out")
    hp = sub.add_parser("hold", help="put a raw DAC code on one output (calibration)")
    hp.add_argument("output", type=int, help=f"DAC output 0..{P.N_CHANNELS - 1}")
    hp.add_argument("code", type=int, help=f"0..{P.CODE_MAX}")
    hp.add_argument("--seconds", type=float, default=30.0)
    pp = sub.add_parser("pulse", help="one muscle to VOLTS through the full rig, capture, vent")
    pp.add_argument("module", type=int, help="1 = the module at the base")
    pp.add_argument("muscle", choices=MUSCLES)
    pp.add_argument("volts", type=float)
    pp.add_argument("--modules", type=int, default=None, help="modules on the robot (default: MODULE)")
    pp.add_argument("--seconds", type=float, default=None, help="settle time (default: the config's)")
    pp.add_argument("--out", default=None, help="save the captured frame as a PNG")
    args = ap.parse_args(argv)
    if getattr(args, "out", None) is not None:
        try:
            require_folder(args.out)  # before any air: a typo in the folder costs no pulse
        except WriteError as e:
            ap.error(str(e))
    cfg = load_rig_config(args.rig, args.set)
    if cfg.get("kind") not in ("hardware", "emulated"):
        ap.error(f"--rig {args.rig} is not a hardware rig")
    previous = signal.signal(signal.SIGTERM, raise_on_sigterm)
    try:
        if args.cmd == "snapshot":
            camera = OpenCVCamera.from_config(cfg["camera"])
            try:
                image = camera.read()
            finally:
                camera.close()
            write_image(args.out, image)
            result: dict = {"out": args.out, "size": [image.shape[1], image.shape[0]]}
        elif args.cmd == "pulse":
            if args.seconds is not None:
                cfg["settle_s"] = args.seconds
            n = args.modules or args.module
            volts = np.zeros((n, 3))
            volts[args.module - 1, MUSCLES.index(args.muscle)] = args.volts
            with make_hardware_rig(cfg, n) as rig:
                applied = rig.apply(volts)
                codes = rig.codes_for(applied)
                frame = rig.step(applied)
            if args.out:
                write_image(args.out, frame.image)
            result = {"volts": applied.tolist(), "codes": codes, "out": args.out}
        else:
            link, device = _open_link(cfg, None)
            try:
                result = dict(link.identity, port=link.port)
                if args.cmd == "hold":
                    result.update(_hold(cfg, link, args.output, args.code, args.seconds))
            finally:
                link.close()
                if device is not None:
                    device.close()
    except RigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
