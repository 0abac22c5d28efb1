"""The firmware's protocol unit, compiled for the host with the system g++ (firmware/Makefile)."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import yaml

from src.rig import protocol as P

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"


def make(*targets: str) -> subprocess.CompletedProcess:
    assert shutil.which("make") and shutil.which("g++"), "make and g++ are needed to test the firmware"
    return subprocess.run(["make", "-C", str(FIRMWARE), *targets], capture_output=True, text=True,
                          timeout=120)


def test_host_compiled_firmware_tests_pass():
    result = make("test")
    assert result.returncode == 0, result.stdout + result.stderr
    assert "firmware protocol tests passed" in result.stdout


def header_defines() -> dict[str, str]:
    text = (FIRMWARE / "srdac" / "src" / "protocol.h").read_text()
    return dict(re.findall(r"^#define (SRDAC_\w+) (\S+)", text, flags=re.M))


def test_python_protocol_constants_match_the_firmware_header():
    d = header_defines()
    assert d["SRDAC_NAME"] == f'"{P.NAME}"'
    assert d["SRDAC_VERSION"] == f'"{P.VERSION}"'
    assert int(P.VERSION.split(".")[0]) == P.PROTOCOL_MAJOR
    for name, value in {"CHANNELS": P.N_CHANNELS, "CODE_MAX": P.CODE_MAX, "LINE_MAX": P.LINE_MAX,
                        "SEQ_MAX": P.SEQ_MAX, "WATCHDOG_DEFAULT_MS": P.WATCHDOG_DEFAULT_MS,
                        "WATCHDOG_MIN_MS": P.WATCHDOG_MIN_MS, "WATCHDOG_MAX_MS": P.WATCHDOG_MAX_MS}.items():
        assert int(d[f"SRDAC_{name}"]) == value, name


def test_sketch_baud_rate_matches_the_hardware_config():
    sketch = (FIRMWARE / "srdac" / "srdac.ino").read_text()
    baud = int(re.search(r"BAUD = (\d+);", sketch).group(1))
    cfg = yaml.safe_load((ROOT / "conf" / "rig" / "hardware.yaml").read_text())
    assert cfg["serial"]["baudrate"] == baud
