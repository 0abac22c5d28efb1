"""The serial link to the SRDAC firmware: checksummed requests, acknowledged codes, retries.

A request that still fails after `serial.retries` raises LinkError; venting after such a failure is
the caller's job (HardwareRig does it). The firmware's own watchdog covers a host that goes quiet.
"""

from __future__ import annotations

import logging
import time

import serial

from src.rig import protocol as P
from src.rig.base import RigError

log = logging.getLogger(__name__)


class LinkError(RigError):
    """The device did not answer a request correctly (after retries), or refused it."""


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
