"""The bring-up tools (`python -m src.rig.hardware ...`) on the emulated rig."""

from __future__ import annotations

import json

import cv2
import numpy as np

from src.rig.hardware_cli import main


def run(capsys, *argv: str) -> tuple[int, dict | str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, (json.loads(out.strip().splitlines()[-1]) if rc == 0 else err)


def test_info_identifies_the_emulated_firmware(capsys):
    rc, result = run(capsys, "--rig", "emulated", "info")
    assert rc == 0 and result["name"] == "SRDAC" and result["channels"] == 16


def test_hold_reports_the_expected_volts(capsys):
    rc, result = run(capsys, "--rig", "emulated", "hold", "7", "512", "--seconds", "0.1")
    assert rc == 0 and result["code"] == 512 and abs(result["expected_volts"] - 2.5) < 1e-9


def test_pulse_moves_one_muscle_and_saves_the_frame(capsys, tmp_path):
    out = tmp_path / "pulse.png"
    rc, result = run(capsys, "--rig", "emulated", "--set", "sim.scene.noise_std=0",
                     "pulse", "2", "right", "3.0", "--out", str(out))
    assert rc == 0
    assert result["codes"][5] == round(3.0 / 5.0 * 1024) and sum(result["codes"]) == result["codes"][5]
    assert cv2.imread(str(out)).shape == (640, 480, 3)


def test_snapshot_saves_a_camera_frame(capsys, tmp_path):
    video = str(tmp_path / "cam.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for _ in range(3):
        writer.write(np.zeros((24, 32, 3), np.uint8))
    writer.release()
    out = tmp_path / "snap.png"
    sets = [f"camera.device={video}", "camera.width=32", "camera.height=24", "camera.fourcc=null",
            "camera.flush_frames=1"]
    rc, result = run(capsys, *(a for s in sets for a in ("--set", s)), "snapshot", str(out))
    assert rc == 0 and result["size"] == [32, 24] and out.exists()


def test_a_missing_port_is_reported_not_raised(capsys):
    rc, err = run(capsys, "--set", "serial.port=/dev/no-such-srdac", "--set", "serial.boot_wait_s=0", "info")
    assert rc == 1 and "serial port '/dev/no-such-srdac': cannot open" in err
