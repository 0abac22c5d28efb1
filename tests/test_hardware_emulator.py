"""The Python twin of the firmware (src.rig.emulated.FirmwareModel) against the C unit."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import pytest

from src.rig import protocol as P
from src.rig.emulated import FirmwareModel

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
VECTORS = FIRMWARE / "test" / "vectors.txt"


class Harness:
    """The C test runner's mock board, in Python: DAC outputs as written, replies as sent."""

    def __init__(self, now: int) -> None:
        self.outputs = [0] * P.N_CHANNELS
        self.replies: list[str] = []
        self.now = now
        self.model = FirmwareModel(self._write, lambda line: self.replies.append(line.decode("latin-1")), now)

    def _write(self, channel: int, code: int) -> None:
        assert 0 <= channel < P.N_CHANNELS and 0 <= code <= P.CODE_MAX
        self.outputs[channel] = code

    def feed(self, data: bytes) -> None:
        self.model.feed_bytes(data, self.now)

    def tick(self, ms: int) -> None:
        self.now = (self.now + ms) & 0xFFFFFFFF
        self.model.tick(self.now)

    def outputs_text(self) -> str:
        return " ".join(map(str, self.outputs))


def run_script(lines: list[str], transcript: bool) -> list[str]:
    """Run vectors (transcript=False: assert every step) or print a transcript, like test_protocol."""
    out: list[str] = []
    h: Harness | None = None
    for lineno, line in enumerate(lines, 1):
        if not line or line.startswith("#"):
            continue
        op, _, arg = line.partition(" ")
        if transcript and h is not None:
            out += [f"< {r}" for r in h.replies] + [f"= {h.outputs_text()}"]
            h.replies.clear()
        where = f"vectors.txt:{lineno}"
        if op not in ("<", "=") and h is not None:
            assert not h.replies, f"{where}: unexpected reply {h.replies[0]!r}"
        if op == "boot":
            h = Harness(int(arg))
            continue
        assert h is not None, f"{where}: step before the first boot"
        if op == ">":
            h.feed(arg.replace("\\r", "\r").encode("latin-1") + b"\n")
        elif op == "x":
            h.feed(bytes.fromhex(arg))
        elif op == "long":
            h.feed(b"x" * int(arg) + b"\n")
        elif op == "<":
            assert h.replies, f"{where}: expected {arg!r}, got no reply"
            assert h.replies.pop(0) == arg, where
        elif op == "t":
            h.tick(int(arg))
        elif op == "=":
            assert h.outputs_text() == arg, where
        else:
            raise AssertionError(f"{where}: unknown step {op!r}")
    if transcript and h is not None:
        out += [f"< {r}" for r in h.replies] + [f"= {h.outputs_text()}"]
    elif h is not None:
        assert not h.replies, f"unmatched reply at the end: {h.replies[0]!r}"
    return out


def test_python_model_passes_the_firmware_vectors():
    run_script(VECTORS.read_text().splitlines(), transcript=False)


def test_python_model_matches_the_c_firmware_on_random_input(tmp_path: Path):
    """Differential fuzz: the same random byte stream through both; every reply and output equal."""
    assert shutil.which("make") and shutil.which("g++"), "make and g++ are needed to test the firmware"
    build = subprocess.run(["make", "-C", str(FIRMWARE), "build/test_protocol"], capture_output=True,
                           text=True, timeout=120)
    assert build.returncode == 0, build.stdout + build.stderr
    rng = random.Random(7)
    alphabet = b"0123456789 IASRVWQx*-+\r\x00\xff"
    script = ["boot 4294966000"]
    for _ in range(1500):
        payload = bytes(rng.choice(alphabet) for _ in range(rng.randrange(0, 140)))
        if rng.random() < 0.5:  # a correct checksum, so the frame gets past the CRC check
            body = payload.replace(b"*", b"")
            payload = body + b"*%02X" % P.crc8(body)
        if rng.random() < 0.3:  # well-formed commands, so outputs really move and the watchdog arms
            payload = P.encode_request(rng.randrange(256), "A", [rng.randrange(1024) for _ in range(16)])[:-1]
        cut = rng.randrange(len(payload) + 1)
        script += [f"x {payload[:cut].hex()}", "x " + (payload[cut:] + b"\n").hex()]
        if rng.random() < 0.3:
            script.append(f"t {rng.choice([1, 50, 2999, 3000, 3001, 10000])}")
    path = tmp_path / "script.txt"
    path.write_text("\n".join(script) + "\n")
    c = subprocess.run([str(FIRMWARE / "build" / "test_protocol"), "--transcript", str(path)],
                       capture_output=True, timeout=60)
    assert c.returncode == 0, c.stderr
    c_lines = c.stdout.decode("latin-1").splitlines()
    py_lines = run_script(script, transcript=True)
    assert sum(line.startswith("< - WD") for line in py_lines) > 0  # the fuzz reached the watchdog
    assert sum(" OK A " in line for line in py_lines) > 100
    assert c_lines == py_lines


def test_watchdog_zeroes_outputs_after_timeout_and_valid_frames_feed_it():
    h = Harness(now=0)
    h.replies.clear()
    h.feed(P.encode_request(1, "W", [500]))
    h.feed(P.encode_request(2, "S", [4, 800]))
    assert h.outputs[4] == 800
    h.tick(499)
    assert h.outputs[4] == 800
    h.feed(P.encode_request(3, "R"))     # a read-back is a valid frame: the timer restarts
    h.tick(499)
    assert h.outputs[4] == 800
    h.feed(b"4 R*00\n")                  # a corrupted frame is not
    h.tick(1)
    assert h.outputs == [0] * P.N_CHANNELS and h.model.codes == [0] * P.N_CHANNELS
    assert h.replies[-1] == P.frame("- WD").decode().rstrip("\n")


def test_crc_check_value_and_framing():
    assert P.crc8(b"123456789") == 0xF4
    assert P.encode_request(0, "I") == b"0 I*B7\n"
    reply = P.parse_reply(P.frame("5 OK R " + " ".join(["7"] * 16)))
    assert reply.seq == 5 and reply.cmd == "R" and reply.codes == [7] * 16


@pytest.mark.parametrize("line, match", [
    (b"5 OK R 1*00\n", "bad checksum"),
    (b"5 OK R 1\n", "no '\\*HH' checksum"),
    (P.frame("5 HELLO"), "unknown kind"),
    (P.frame("999 OK R"), "bad sequence"),
])
def test_parse_reply_rejects_bad_lines(line: bytes, match: str):
    with pytest.raises(P.ProtocolError, match=match):
        P.parse_reply(line)


def test_encode_request_refuses_what_the_firmware_would_reject():
    with pytest.raises(ValueError, match="sequence"):
        P.encode_request(256, "R")
    with pytest.raises(ValueError, match="command"):
        P.encode_request(0, "Z")
    with pytest.raises(ValueError, match="argument"):
        P.encode_request(0, "S", [1, -5])
