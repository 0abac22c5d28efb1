"""The SRDAC serial line protocol, host side: framing, checksums, replies.

The firmware (`firmware/srdac/src/protocol.h`, which documents the protocol) and the emulated
device (`src.rig.emulated`) speak it; the constants here must match the header, and a test reads
the header to make sure they do.

    python -m src.rig.protocol "0 I"     # print a framed request, e.g. to type into a serial monitor
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

NAME = "SRDAC"
VERSION = "1.0"
PROTOCOL_MAJOR = 1          # a driver accepts any firmware VERSION with this major number
N_CHANNELS = 16
CODE_MAX = 1023
LINE_MAX = 127
SEQ_MAX = 255
WATCHDOG_DEFAULT_MS = 3000
WATCHDOG_MIN_MS = 100
WATCHDOG_MAX_MS = 60000
COMMANDS = "IASRVW"
ERRORS = ("CRC", "FORMAT", "LONG", "CMD", "ARGS", "RANGE")


class ProtocolError(ValueError):
    """A line that is not a well-formed, correctly checksummed SRDAC frame."""


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS: polynomial 0x07, initial value 0, no reflection (check value 0xF4)."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def frame(payload: str) -> bytes:
    """`payload` with its checksum and the line end: what goes on the wire."""
    raw = payload.encode("ascii")
    return raw + b"*%02X\n" % crc8(raw)


def encode_request(seq: int, cmd: str, args: tuple[int, ...] | list[int] = ()) -> bytes:
    if not 0 <= seq <= SEQ_MAX:
        raise ValueError(f"sequence number {seq} outside 0..{SEQ_MAX}")
    if cmd not in COMMANDS or len(cmd) != 1:
        raise ValueError(f"unknown SRDAC command {cmd!r} (expected one of {COMMANDS})")
    for a in args:
        if not isinstance(a, int) or isinstance(a, bool) or a < 0:
            raise ValueError(f"SRDAC {cmd} argument {a!r} is not a non-negative integer")
    return frame(" ".join([str(seq), cmd, *map(str, args)]))


@dataclass(frozen=True)
class Reply:
    """One line from the device. `seq` is None for unsolicited lines and untrusted-request errors."""

    seq: int | None
    kind: str                       # OK, ERR, BOOT or WD
    cmd: str = ""                   # OK: the command answered
    values: tuple[str, ...] = ()    # OK: its values; ERR: (reason,); BOOT: (name, version)
    raw: bytes = b""

    @property
    def codes(self) -> list[int]:
        """The output codes an OK A/S/R/V reply carries."""
        if self.kind != "OK" or self.cmd not in "ASRV" or len(self.values) != N_CHANNELS:
            raise ProtocolError(f"reply {self.raw!r} carries no {N_CHANNELS} output codes")
        try:
            return [int(v) for v in self.values]
        except ValueError as e:
            raise ProtocolError(f"reply {self.raw!r}: non-numeric code ({e})") from None


def parse_reply(line: bytes) -> Reply:
    """Check the checksum and split a device line (with or without its line end)."""
    text = line.rstrip(b"\r\n")
    body, star, check = text.rpartition(b"*")
    if not star or len(check) != 2:
        raise ProtocolError(f"reply {line!r} has no '*HH' checksum")
    try:
        expected = int(check, 16)
    except ValueError:
        raise ProtocolError(f"reply {line!r}: checksum {check!r} is not hex") from None
    if crc8(body) != expected:
        raise ProtocolError(f"reply {line!r}: bad checksum (got {check.decode(errors='replace')}, "
                            f"computed {crc8(body):02X})")
    try:
        tokens = body.decode("ascii").split(" ")
    except UnicodeDecodeError:
        raise ProtocolError(f"reply {line!r} is not ASCII") from None
    if len(tokens) < 2:
        raise ProtocolError(f"reply {line!r} is too short")
    seq_tok, kind, rest = tokens[0], tokens[1], tokens[2:]
    if seq_tok == "-":
        seq = None
    elif seq_tok.isdigit() and int(seq_tok) <= SEQ_MAX:
        seq = int(seq_tok)
    else:
        raise ProtocolError(f"reply {line!r}: bad sequence field {seq_tok!r}")
    if kind == "OK":
        if not rest or rest[0] not in COMMANDS:
            raise ProtocolError(f"reply {line!r}: OK without a known command")
        return Reply(seq, kind, rest[0], tuple(rest[1:]), text)
    if kind == "ERR" and len(rest) == 1:
        return Reply(seq, kind, "", tuple(rest), text)
    if seq is None and kind == "BOOT" and len(rest) == 2:
        return Reply(seq, kind, "", tuple(rest), text)
    if seq is None and kind == "WD" and not rest:
        return Reply(seq, kind, "", (), text)
    raise ProtocolError(f"reply {line!r}: unknown kind {kind!r}")


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    sys.stdout.write(frame(args[0]).decode("ascii"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
