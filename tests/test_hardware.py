"""The hardware driver against the emulated SRDAC device (a pseudo-terminal); `rig=emulated` end to end."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import serial

from src.config import load_rig_config
from src.rig import Frame, RigError, make_rig
from src.rig import protocol as P
from src.rig.camera import CameraError, OpenCVCamera
from src.rig.emulated import EmulatedDevice
from src.rig.hardware import HardwareRig
from src.rig.hardware_config import Calibration, channel_map
from src.rig.hardware_link import LinkError, SerialLink

FAST = ["serial.boot_wait_s=0"]  # the emulated board does not reset when the port opens
LSB = 5.0 / 1024  # one DAC step at vref 5 V


class StubCamera:
    """Stands in for the webcam where only the serial side is under test."""

    def __init__(self) -> None:
        self.captures = 0
        self.frames: list[int] = []
        self.closed = False

    def capture(self, volts: np.ndarray, frames: int = 1) -> Frame:
        self.captures += 1
        self.frames.append(frames)
        return Frame(image=np.zeros((4, 4, 3), np.uint8), volts=volts)

    def close(self) -> None:
        self.closed = True


def hw_cfg(*overrides: str) -> dict:
    return load_rig_config("hardware", [*FAST, *overrides])


@pytest.fixture
def device():
    d = EmulatedDevice()
    yield d
    d.close()


@pytest.fixture
def rig(device):
    r = HardwareRig(hw_cfg(), 2, camera=StubCamera(), port=device.port)
    yield r
    r.close()


def wire_codes(device: EmulatedDevice) -> list[list[int]]:
    """The codes of every well-formed A frame the device received."""
    out = []
    for line, cmd in zip(device.received, device.received_commands(), strict=True):
        if cmd == "A":
            out.append([int(t) for t in line.split(b"*")[0].split(b" ")[2:]])
    return out


# --- handshake, conversion, safety of what reaches the wire ---------------------------------------
def test_open_identifies_firmware_sets_watchdog_and_vents(device):
    with HardwareRig(hw_cfg("firmware.watchdog_ms=1234"), 1, camera=StubCamera(), port=device.port) as rig:
        assert rig.link.identity == {"name": "SRDAC", "version": P.VERSION, "channels": 16,
                                     "watchdog_ms": 3000}
        assert device.model.watchdog_ms == 1234
        assert [c for c in device.received_commands() if c != "?"] == ["I", "W", "V"]


def test_open_waits_for_the_boot_line_of_a_board_that_resets(device):
    # A real Mega resets when the port opens and prints its boot line about 1.5 s later. The reset
    # starts from the opener, so a slow machine cannot put the boot line before the port is open
    # (pyserial flushes input on open, and the link would then wait out boot_wait_s).
    def open_and_reset(**kwargs):
        ser = serial.Serial(**kwargs)
        threading.Timer(0.15, device.reboot).start()
        return ser

    link = SerialLink(device.port, boot_wait_s=10.0, watchdog_ms=1234, opener=open_and_reset)
    t0 = time.monotonic()
    try:
        assert link.open()["name"] == "SRDAC"
        elapsed = time.monotonic() - t0
        # the reboot restores the default watchdog: the link's setting reached the board after it
        assert device.model.watchdog_ms == 1234
    finally:
        link.close()
    assert elapsed < 5.0  # ended by the boot line, not by waiting out boot_wait_s (10 s)


def test_wrong_firmware_version_is_refused(device, monkeypatch):
    monkeypatch.setattr(P, "VERSION", "2.0")  # the emulated firmware now reports 2.0
    with pytest.raises(LinkError, match=r"version 2.0 .*needs 1.x"):
        HardwareRig(hw_cfg(), 1, camera=StubCamera(), port=device.port)


def test_missing_serial_port_is_a_clear_error():
    camera = StubCamera()
    with pytest.raises(LinkError, match="serial port '/dev/no-such-srdac': cannot open"):
        HardwareRig(hw_cfg(), 1, camera=camera, port="/dev/no-such-srdac")
    assert camera.closed


def test_volts_become_calibrated_codes_on_the_mapped_outputs(device):
    cfg = hw_cfg("channel_map=[[15,3,8],[0,1,2]]", "calibration={3:{codes:[0,1023],volts:[0.0,4.0]}}")
    with HardwareRig(cfg, 2, camera=StubCamera(), port=device.port) as rig:
        rig.apply([[2.5, 2.0, 1.0], [0.0, 0.01, 5.0]])
        out = device.outputs
        assert out[15] == round(2.5 / LSB)        # ideal transfer
        assert out[3] == round(2.0 / 4.0 * 1023)  # calibrated output: 4 V at full scale
        assert out[8] == round(1.0 / LSB)
        assert out[0] == 0 and out[1] == 2 and out[2] == 1023
        assert sum(1 for c in out if c) == 5
        np.testing.assert_allclose(rig.volts_for(out), rig.volts, atol=LSB)


def test_out_of_range_and_nan_voltages_never_reach_the_wire(rig, device):
    rig.apply([9.0, -3.0, 2.5, 1e9, -1e9, 0.0])  # clipped to [0, 5] by the rig
    assert wire_codes(device)[-1][:6] == [1023, 0, 512, 1023, 0, 0]
    n_before = len(device.received)
    for bad in (np.nan, np.inf):
        with pytest.raises(RigError, match="non-finite voltage"):
            rig.apply([0.0, bad, 1.0, 1.0, 1.0, 1.0])
        assert device.received_commands()[-1] == "V"  # vented instead
    assert all(max(codes) <= P.CODE_MAX for codes in wire_codes(device))
    assert not any(b"nan" in line.lower() or b"inf" in line.lower() for line in device.received)
    assert device.outputs == [0] * 16 and len(device.received) > n_before
    # Below the base class's checks too: the driver itself refuses NaN and sends nothing.
    n_before = len(device.received)
    with pytest.raises(RigError, match="module 1 muscle left"):
        rig._send(np.array([[np.nan, 0, 0], [0, 0, 0]]))
    assert len(device.received) == n_before


@pytest.mark.parametrize("rows, match", [
    ([[0, 1, 2]], "at least 2 rows"),
    ([[0, 1, 2], [2, 3, 4]], r"outputs \[2\]"),
    ([[0, 1, 2], [3, 4, 16]], "module 2 right -> 16"),
])
def test_channel_map_is_validated(rows, match):
    with pytest.raises(RigError, match=match):
        channel_map(rows, 2)


def test_calibration_tables_are_validated():
    with pytest.raises(RigError, match="output 4: codes and volts must both increase"):
        Calibration(5.0, {4: ([0, 512, 400], [0.0, 2.5, 4.0])})
    cal = Calibration(5.0, {4: ([0, 512, 1023], [0.1, 2.6, 5.0])})
    assert cal.to_code(4, 0.0) == 0 and cal.to_code(4, 2.6) == 512 and cal.to_code(4, 9.0) == 1023


# --- failures: retry, then vent and raise ---------------------------------------------------------
def test_a_garbled_request_is_retried(rig, device):
    device.garble_requests = 1
    rig.apply([1.0, 2.0, 3.0, 0, 0, 0])
    assert device.outputs[:3] == [round(1 / LSB), round(2 / LSB), round(3 / LSB)]
    assert "?" in device.received_commands()  # the garbled copy


def test_timeout_raises_clear_error_and_last_frame_is_a_vent(rig, device):
    rig.link.reply_timeout_s = 0.05
    device.mute = True  # the device acts on requests but its replies never arrive
    with pytest.raises(RigError, match=rf"serial port '{device.port}'.*no reply within 0.05 s.*sent a vent"):
        rig.apply([3.0, 0, 0, 0, 0, 0])
    assert device.received_commands()[-1] == "V"
    assert device.outputs == [0] * 16
    with pytest.raises(RigError, match="refusing to pressurize"):  # no silent recovery
        rig.apply([1.0, 0, 0, 0, 0, 0])
    rig.close()
    assert device.received_commands()[-1] == "V"
    assert wire_codes(device)[-1][0] == round(3.0 / LSB)  # the refused command never went out


def test_bad_checksum_raises_clear_error_and_last_frame_is_a_vent(rig, device):
    rig.link.reply_timeout_s = 0.05
    device.corrupt_replies = True
    with pytest.raises(RigError, match=r"bad checksum.*sent a vent"):
        rig.apply([0, 0, 0, 4.0, 0, 0])
    assert device.received_commands()[-1] == "V"
    assert device.outputs == [0] * 16


def test_a_device_reset_mid_run_raises_and_vents(rig, device):
    rig.apply([2.0, 2.0, 2.0, 0, 0, 0])
    device.reboot()  # brown-out or firmware crash: the outputs drop to 0 behind the host's back
    with pytest.raises(RigError, match="device restarted"):
        rig.settle()
    assert device.received_commands()[-1] == "V"


def test_a_rejected_request_fails_at_once(rig):
    with pytest.raises(LinkError, match=r"rejected S \(RANGE\)"):
        rig.link.request("S", [16, 5])


# --- the watchdog, end to end with the device's real clock ----------------------------------------
def test_watchdog_zeroes_outputs_when_the_host_goes_quiet(device):
    cfg = hw_cfg("firmware.watchdog_ms=300", "firmware.keepalive_s=0.05")
    with HardwareRig(cfg, 1, camera=StubCamera(), port=device.port) as rig:
        rig.apply([2.0, 0, 0])
        assert device.outputs[0] == round(2.0 / LSB)
        deadline = time.monotonic() + 2.0
        while any(device.outputs) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert device.outputs == [0] * 16
        assert P.frame("- WD").rstrip(b"\n") in device.sent
        with pytest.raises(RigError, match="watchdog zeroed them"):
            rig.settle()
        assert device.received_commands()[-1] == "V"


def test_settling_keeps_the_watchdog_fed(device):
    # a watchdog 20 keep-alive periods long: a loaded CI machine may stall a thread for a few hundred ms
    cfg = hw_cfg("firmware.watchdog_ms=1000", "firmware.keepalive_s=0.05", "settle_s=1.5")
    with HardwareRig(cfg, 1, camera=StubCamera(), port=device.port) as rig:
        rig.apply([0, 1.0, 0])
        reads = device.received_commands().count("R")
        rig.settle()  # longer than the watchdog, but read-backs keep the pressure on
        assert device.outputs[1] == round(1.0 / LSB)
        # it did wait past the watchdog (1.5 s / 1 s), feeding it on the way: not one read-back but many
        assert device.received_commands().count("R") - reads >= 3
        frame = rig.capture()
        np.testing.assert_array_equal(frame.volts, [[0, 1.0, 0]])


# --- the camera ---------------------------------------------------------------------------------
def write_video(path: Path, n_frames: int, size=(64, 48), bgr=(255, 0, 0)) -> str:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, size)
    for _ in range(n_frames):
        writer.write(np.full((size[1], size[0], 3), bgr, np.uint8))
    writer.release()
    return str(path)


def test_missing_camera_fails_before_any_pressure(device):
    cfg = hw_cfg("camera.device=/dev/no-such-camera")
    with pytest.raises(CameraError, match="camera '/dev/no-such-camera': cannot open"):
        HardwareRig(cfg, 1, port=device.port)
    time.sleep(0.05)
    assert device.received == [] and device.outputs == [0] * 16  # the serial port was never opened


def test_make_rig_hardware_opens_the_camera_first():
    cfg = load_rig_config("hardware", ["camera.device=/dev/no-such-camera", "serial.port=/dev/no-such-srdac"])
    with pytest.raises(CameraError, match="no-such-camera"):
        make_rig(cfg, 5)


def test_camera_reads_fresh_rgb_frames_and_reports_when_none_come(tmp_path):
    video = write_video(tmp_path / "cam.avi", n_frames=4)
    cam = OpenCVCamera(video, 64, 48, fourcc=None, flush_frames=1)
    image = cam.read()  # frame 1 was the check at open, frame 2 flushed, frame 3 read
    assert image.shape == (48, 64, 3) and image[0, 0, 2] > 200 and image[0, 0, 0] < 50  # BGR -> RGB
    with pytest.raises(CameraError, match=r"returned no frame \(after flushing\)"):
        cam.read()  # frame 4 flushed, then nothing
    cam.close()


def test_camera_averages_the_frames_it_is_asked_for(tmp_path):
    path = tmp_path / "ramp.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for grey in (10, 20, 40, 80, 120, 160, 200):
        writer.write(np.full((48, 64, 3), grey, np.uint8))
    writer.release()
    cam = OpenCVCamera(str(path), 64, 48, fourcc=None, flush_frames=1)  # 10: the check at open, 20 flushed
    assert abs(float(cam.read(frames=3).mean()) - 80) < 3  # mean of 40, 80, 120
    with pytest.raises(CameraError, match=r"no frame \(frame 2 of 2 to average\)"):
        cam.read(frames=2)  # 160 flushed, 200 read, then the video ends
    cam.close()


def test_rig_asks_the_camera_for_frames_per_capture(device):
    camera = StubCamera()
    with HardwareRig({**hw_cfg(), "frames_per_capture": 8}, 1, camera=camera, port=device.port) as rig:
        rig.capture()
    assert camera.frames == [8]


def test_camera_that_opens_but_returns_no_frame_is_a_clear_error():
    class Silent:
        released = False

        def __init__(self, *args):
            pass

        def isOpened(self):
            return True

        def set(self, *args):
            return True

        def read(self):
            return False, None

        def release(self):
            Silent.released = True

    with pytest.raises(CameraError, match=r"camera 0: returned no frame \(the first frame\)"):
        OpenCVCamera(0, opener=Silent)
    assert Silent.released


def test_camera_with_another_size_is_refused(tmp_path):
    video = write_video(tmp_path / "small.avi", n_frames=2)
    with pytest.raises(CameraError, match="delivers 64x48, configured 1920x1080"):
        OpenCVCamera(video, 1920, 1080, fourcc=None)


# --- configuration --------------------------------------------------------------------------------
def test_hardware_config_has_both_settle_times():
    cfg = load_rig_config("hardware")
    assert cfg["settle"] == {"control_s": 5.0, "capture_s": 1.0}
    assert cfg["settle_s"] == 5.0
    assert load_rig_config("hardware", ["settle_s=${rig.settle.capture_s}"])["settle_s"] == 1.0
    assert cfg["v_max"] == load_rig_config("sim")["v_max"]  # one robot, one command range


def test_emulated_config_reuses_the_sim_config():
    emu = load_rig_config("emulated")
    assert emu["sim"] == load_rig_config("sim")
    assert emu["settle_s"] == 0.0 and emu["kind"] == "emulated" and emu["v_max"] == emu["sim"]["v_max"]
    hw = load_rig_config("hardware")
    assert {k: emu[k] for k in ("channel_map", "dac", "firmware", "calibration")} == \
           {k: hw[k] for k in ("channel_map", "dac", "firmware", "calibration")}
    assert load_rig_config("emulated", ["sim.scene.noise_std=0"])["sim"]["scene"]["noise_std"] == 0


# --- rig=emulated end to end ----------------------------------------------------------------------
@pytest.fixture
def emulated():
    rig = make_rig(load_rig_config("emulated", ["sim.scene.noise_std=0"]), 2)
    yield rig
    rig.close()


def test_emulated_closed_loop_round_trip(emulated):
    rig = emulated
    with rig:
        rest = rig.step(np.zeros(6))
        volts = np.array([[4.2, 0.0, 0.3], [0.0, 1.7, 5.0]])
        bent = rig.step(volts)
        assert np.abs(rig.sim_volts - volts)[volts < 5].max() <= LSB / 2 + 1e-9
        assert np.abs(rig.sim_volts - volts).max() <= LSB  # 5 V is one step above the top code
        np.testing.assert_array_equal(bent.volts, volts)
        assert bent.labels is not None and bent.labels.shape == bent.image.shape[:2]
        assert np.linalg.norm(bent.tip_mm - rest.tip_mm) > 20.0  # the robot moved
        changed = np.any(bent.image != rest.image, axis=2).mean()
        assert changed > 0.01, f"only {changed:.2%} of the pixels changed"
    assert rig.device.received_commands()[-1] == "V"
    np.testing.assert_array_equal(rig.sim_volts, 0)


def interrupt_main_after(delay_s: float, signum: int) -> threading.Timer:
    timer = threading.Timer(delay_s, signal.pthread_kill, (threading.main_thread().ident, signum))
    timer.start()
    return timer


@pytest.mark.parametrize("signum, exc", [(signal.SIGINT, KeyboardInterrupt), (signal.SIGTERM, SystemExit)])
def test_interrupt_during_a_control_loop_ends_with_a_vent(emulated, signum, exc):
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    sigterm_before = signal.getsignal(signal.SIGTERM)
    rng = np.random.default_rng(0)
    steps = 0
    try:
        with pytest.raises(exc), emulated as rig:
            rig.step(rng.uniform(0.5, 5.0, size=6))  # one step first: a loaded machine may need > 0.3 s for it
            steps += 1
            timer = interrupt_main_after(0.3, signum)
            deadline = time.monotonic() + 20.0
            while time.monotonic() < deadline:
                rig.step(rng.uniform(0.5, 5.0, size=6))
                steps += 1
        timer.join()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert steps > 0 and "A" in emulated.device.received_commands()  # it was driving when the signal came
    assert emulated.device.received_commands()[-1] == "V"
    assert emulated.device.outputs == [0] * 16
    np.testing.assert_array_equal(emulated.sim_volts, 0)
    assert signal.getsignal(signal.SIGTERM) is sigterm_before and not emulated.link.is_open


def test_emulated_captures_repeat_under_the_same_noise_seed():
    with make_rig(load_rig_config("emulated"), 1) as rig:
        volts = [1.0, 3.0, 0.0]
        rig.reseed(3)
        first = rig.step(volts).image
        rig.reseed(3)
        again = rig.step(volts).image
        rig.reseed(4)
        other = rig.step(volts).image
    np.testing.assert_array_equal(first, again)
    assert np.any(first != other)
