"""The bring-up and calibration tools behind `python -m src.rig.hardware` (usage: that module's
docstring and docs/hardware.md). Every one vents before it returns, and prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time

import numpy as np

from src.core.labels import MUSCLES
from src.data.atomic import WriteError, require_folder, write_image
from src.rig import hardware
from src.rig import protocol as P
from src.rig.base import RigError, raise_on_sigterm
from src.rig.camera import OpenCVCamera
from src.rig.hardware_config import Calibration
from src.rig.hardware_link import LinkError, SerialLink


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


def _link_command(cfg: dict, args: argparse.Namespace) -> dict:
    """`info` and `hold`: the serial link alone, no camera."""
    link, device = _open_link(cfg, None)
    try:
        result = dict(link.identity, port=link.port)
        if args.cmd == "hold":
            result.update(_hold(cfg, link, args.output, args.code, args.seconds))
    finally:
        link.close()
        if device is not None:
            device.close()
    return result


def _snapshot(cfg: dict, args: argparse.Namespace) -> dict:
    """One fresh camera frame; the serial port is never opened."""
    camera = OpenCVCamera.from_config(cfg["camera"])
    try:
        image = camera.read()
    finally:
        camera.close()
    write_image(args.out, image)
    return {"out": args.out, "size": [image.shape[1], image.shape[0]]}


def _pulse(cfg: dict, args: argparse.Namespace) -> dict:
    """One muscle to VOLTS through the full rig (clip, settle, capture), vented on leaving the rig."""
    if args.seconds is not None:
        cfg["settle_s"] = args.seconds
    n = args.modules or args.module
    volts = np.zeros((n, 3))
    volts[args.module - 1, MUSCLES.index(args.muscle)] = args.volts
    with hardware.make_hardware_rig(cfg, n) as rig:
        applied = rig.apply(volts)
        codes = rig.codes_for(applied)
        frame = rig.step(applied)
    if args.out:
        write_image(args.out, frame.image)
    return {"volts": applied.tolist(), "codes": codes, "out": args.out}


COMMANDS = {"info": _link_command, "hold": _link_command, "snapshot": _snapshot, "pulse": _pulse}


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m src.rig.hardware", description=hardware.__doc__,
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
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run one tool; 0 with its JSON result on stdout, 1 with the rig error on stderr, 2 for bad usage."""
    from src.config import load_rig_config

    ap = parser()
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
        result = COMMANDS[args.cmd](cfg, args)
    except RigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(json.dumps(result))
    return 0
