"""`rig=emulated`: the real hardware driver, end to end, with no hardware.

    FirmwareModel    a line-by-line Python twin of firmware/srdac/src/protocol.cpp (both run the
                     vectors in firmware/test/vectors.txt, so they cannot drift apart)
    EmulatedDevice   that model behind a pseudo-terminal, on a thread with a real millisecond clock
                     (so the watchdog runs), with fault injection for tests
    SimCamera        the camera stand-in: renders the simulated robot the DAC outputs drive
    EmulatedRig      HardwareRig wired to both; the frames carry the sim's ground truth
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import select
import threading
import time
import tty
from collections.abc import Callable

import numpy as np

from src.rig import protocol as P
from src.rig.base import Frame
from src.rig.hardware import HardwareRig
from src.rig.hardware_config import channel_map

_U32 = 0xFFFFFFFF


class FirmwareModel:
    """The SRDAC firmware's protocol logic. Method for method, check for check, like the C unit."""

    def __init__(self, write_dac: Callable[[int, int], None] | None, send: Callable[[bytes], None],
                 now_ms: int) -> None:
        self._write_dac = write_dac or (lambda channel, code: None)
        self._send = send
        self.codes = [0] * P.N_CHANNELS
        self.watchdog_ms = P.WATCHDOG_DEFAULT_MS
        self.last_valid_ms = now_ms & _U32
        self.line = bytearray()
        self.overflow = False
        self._set_all(None)
        self._reply(None, f"BOOT {P.NAME} {P.VERSION}")

    # --- replies ------------------------------------------------------------------------------
    def _reply(self, seq: int | None, text: str) -> None:
        payload = ("-" if seq is None else str(seq)) + " " + text
        self._send(P.frame(payload).rstrip(b"\n"))

    def _error(self, seq: int | None, reason: str) -> None:
        self._reply(seq, "ERR " + reason)

    def _codes_reply(self, seq: int, cmd: str) -> None:
        self._reply(seq, f"OK {cmd} " + " ".join(map(str, self.codes)))

    def _set_all(self, codes: list[int] | None) -> None:
        for ch in range(P.N_CHANNELS):
            self.codes[ch] = codes[ch] if codes else 0
            self._write_dac(ch, self.codes[ch])

    @staticmethod
    def _parse_uint(tok: bytes, max_digits: int) -> int | None:
        if not 1 <= len(tok) <= max_digits or any(not 0x30 <= b <= 0x39 for b in tok):
            return None
        return int(tok)

    # --- the line handler (protocol.cpp: handle_line) -----------------------------------------
    def _handle_line(self, now_ms: int) -> None:
        """One complete line. Long on purpose: one function like protocol.cpp's, to read side by side with it."""
        line = bytes(self.line)
        n = len(line)
        # 1. Frame: "<payload>*HH" with exactly two hex digits after the last '*'.
        star = line.rfind(b"*")
        if star < 0 or n - star - 1 != 2:
            return self._error(None, "FORMAT")
        hex_digits = b"0123456789abcdefABCDEF"
        if line[star + 1] not in hex_digits or line[star + 2] not in hex_digits:
            return self._error(None, "FORMAT")
        # 2. Checksum before anything in the payload is trusted.
        if P.crc8(line[:star]) != int(line[star + 1:], 16):
            return self._error(None, "CRC")

        # 3. Tokens separated by single spaces.
        max_tokens = 2 + P.N_CHANNELS
        tokens = line[:star].split(b" ")
        empty = any(len(t) == 0 for t in tokens)
        too_many = len(tokens) > max_tokens
        tokens = tokens[:max_tokens]

        seq = self._parse_uint(tokens[0], 3)
        if seq is None or seq > P.SEQ_MAX:
            return self._error(None, "FORMAT")
        if len(tokens) < 2 or empty:
            return self._error(seq, "FORMAT")
        if len(tokens[1]) != 1 or tokens[1] not in (b"I", b"A", b"S", b"R", b"V", b"W"):
            return self._error(seq, "CMD")
        cmd = tokens[1].decode()
        if too_many:
            return self._error(seq, "ARGS")
        args = []
        for tok in tokens[2:]:
            value = self._parse_uint(tok, 5)
            if value is None:
                return self._error(seq, "FORMAT")
            args.append(value)

        # 4. Argument count and range, then act. Nothing changes unless the request is answered OK.
        expected = {"A": P.N_CHANNELS, "S": 2, "W": 1}.get(cmd, 0)
        if len(args) != expected:
            return self._error(seq, "ARGS")
        if cmd == "A":
            if any(a > P.CODE_MAX for a in args):
                return self._error(seq, "RANGE")
            self._set_all(args)
        elif cmd == "S":
            if args[0] >= P.N_CHANNELS or args[1] > P.CODE_MAX:
                return self._error(seq, "RANGE")
            self.codes[args[0]] = args[1]
            self._write_dac(args[0], args[1])
        elif cmd == "V":
            self._set_all(None)
        elif cmd == "W":
            if not P.WATCHDOG_MIN_MS <= args[0] <= P.WATCHDOG_MAX_MS:
                return self._error(seq, "RANGE")
            self.watchdog_ms = args[0]
        self.last_valid_ms = now_ms & _U32

        if cmd == "I":
            self._reply(seq, f"OK I {P.NAME} {P.VERSION} {P.N_CHANNELS} {self.watchdog_ms}")
        elif cmd == "W":
            self._reply(seq, f"OK W {self.watchdog_ms}")
        else:
            self._codes_reply(seq, cmd)

    # --- the public entry points (protocol.h) -------------------------------------------------
    def feed(self, byte: int, now_ms: int) -> None:
        if byte == 0x0A:
            if self.overflow:
                self._error(None, "LONG")
            elif self.line:
                self._handle_line(now_ms)
            self.line.clear()
            self.overflow = False
        elif byte == 0x0D or self.overflow:
            pass  # CR dropped; an overlong line skipped up to its line end
        elif len(self.line) >= P.LINE_MAX:
            self.overflow = True
        else:
            self.line.append(byte)

    def feed_bytes(self, data: bytes, now_ms: int) -> None:
        for byte in data:
            self.feed(byte, now_ms)

    def tick(self, now_ms: int) -> None:
        if not any(self.codes):
            return
        if ((now_ms - self.last_valid_ms) & _U32) < self.watchdog_ms:
            return
        self._set_all(None)
        self._reply(None, "WD")


class EmulatedDevice:
    """A FirmwareModel on the far end of a pseudo-terminal: open `port` with pyserial like a Mega.

    `on_outputs(codes)` runs whenever the outputs change, before the reply that acknowledges the
    change is written, so whoever reads the acknowledgement sees the new outputs already applied.
    Fault injection: `mute` swallows every reply, `corrupt_replies` breaks their checksums,
    `garble_requests` flips a byte in that many of the next received lines, `reboot()` power-cycles.
    """

    def __init__(self, on_outputs: Callable[[list[int]], None] | None = None, poll_s: float = 0.002) -> None:
        self._on_outputs = on_outputs
        self._poll_s = poll_s
        self.mute = False
        self.corrupt_replies = False
        self.garble_requests = 0
        self.received: list[bytes] = []   # every line the device received, as on the wire
        self.sent: list[bytes] = []       # every line it meant to send (before fault injection)
        self._pending: list[bytes] = []
        self._partial = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo or line editing before the host's pyserial sets raw mode
        self.port = os.ttyname(self._slave)
        self.model = FirmwareModel(None, self._pending.append, self._now_ms())
        self._applied = list(self.model.codes)
        self._flush()
        self._thread = threading.Thread(target=self._run, name="srdac-emulator", daemon=True)
        self._thread.start()

    def reboot(self) -> None:
        """A power cycle of the emulated board: outputs to 0, default watchdog, boot line."""
        with self._lock:
            self.model = FirmwareModel(None, self._pending.append, self._now_ms())
            self._flush()

    @staticmethod
    def _now_ms() -> int:
        return int(time.monotonic() * 1000.0) & _U32

    @property
    def outputs(self) -> list[int]:
        with self._lock:
            return list(self.model.codes)

    def _flush(self) -> None:
        """Apply changed outputs first, then write the replies that acknowledge them."""
        if self.model.codes != self._applied:
            self._applied = list(self.model.codes)
            if self._on_outputs is not None:
                self._on_outputs(list(self._applied))
        replies, self._pending[:] = list(self._pending), []
        for line in replies:
            self.sent.append(line)
            if self.mute:
                continue
            if self.corrupt_replies:
                line = line[:-2] + (b"00" if line[-2:] != b"00" else b"11")
            os.write(self._master, line + b"\n")

    def _receive(self, data: bytes) -> bytes:
        """Log complete lines and apply `garble_requests` to them; returns what the model gets."""
        out = bytearray()
        for byte in data:
            self._partial.append(byte)
            if byte == 0x0A:
                line = bytes(self._partial)
                self._partial.clear()
                self.received.append(line)
                if self.garble_requests and len(line) > 2:
                    self.garble_requests -= 1
                    line = bytes([line[0] ^ 0x01]) + line[1:]
                out += line
        return bytes(out)

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], self._poll_s)
            with self._lock:
                if ready:
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        return
                    self.model.feed_bytes(self._receive(data), self._now_ms())
                self.model.tick(self._now_ms())
                self._flush()

    def received_commands(self) -> list[str]:
        """The command letter of every received line that is a valid frame ('?' otherwise)."""
        out = []
        for line in self.received:
            body, star, check = line.rstrip(b"\r\n").rpartition(b"*")
            parts = body.split(b" ")
            crc_ok = f"{P.crc8(body):02X}".encode() == check.upper()
            ok = star and len(check) == 2 and len(parts) > 1 and crc_ok
            out.append(parts[1].decode(errors="replace") if ok else "?")
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


class SimCamera:
    """The camera stand-in: the simulated robot at rest under whatever the DACs output now."""

    def __init__(self, sim, lock: threading.Lock) -> None:
        self.sim = sim
        self._lock = lock

    def capture(self, volts: np.ndarray, frames: int = 1) -> Frame:
        with self._lock:
            self.sim.settle()
            frame = self.sim.capture_mean(frames)
        return dataclasses.replace(frame, volts=volts)

    def close(self) -> None:
        pass  # the sim belongs to the EmulatedRig


class EmulatedRig(HardwareRig):
    """HardwareRig on an EmulatedDevice whose DAC codes drive a SimRig (`rig_cfg["sim"]`).

    The emulated DACs are ideal (volts = vref * code / 1024); `sim_volts` is what the sim received.
    """

    def __init__(self, rig_cfg: dict, n_modules: int) -> None:
        from src.rig.sim import SimRig

        self.sim = SimRig(rig_cfg["sim"], n_modules)
        self._sim_lock = threading.Lock()
        self._wiring = channel_map(rig_cfg["channel_map"], n_modules)
        self._vref = float(rig_cfg["dac"]["vref_v"])
        self.device = EmulatedDevice(on_outputs=self._drive_sim)
        try:
            super().__init__(rig_cfg, n_modules, camera=SimCamera(self.sim, self._sim_lock),
                             port=self.device.port)
        except BaseException:
            self.device.close()
            self.sim.close()
            raise

    def _drive_sim(self, codes: list[int]) -> None:
        volts = np.array([[codes[ch] * self._vref / (P.CODE_MAX + 1) for ch in row] for row in self._wiring])
        with self._sim_lock:
            self.sim.apply(volts)

    def reseed(self, seed: int | list[int]) -> None:
        """The sim's sensor-noise stream, so emulated captures repeat exactly like simulated ones."""
        with self._sim_lock:
            self.sim.reseed(seed)

    @property
    def sim_volts(self) -> np.ndarray:
        with self._sim_lock:
            return self.sim.volts.copy()

    def _close(self) -> None:
        try:
            super()._close()
        finally:
            self.device.close()
            self.sim.close()
