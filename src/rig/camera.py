"""The hardware rig's camera: OpenCV capture (a Logitech C920 at 1920×1080 on the paper's rig).

A webcam keeps a queue of frames; the one read right after the robot settles can be seconds old.
`read()` therefore grabs and drops `flush_frames` frames first, so the image shows the robot now.
"""

from __future__ import annotations

import logging
from typing import Protocol

import cv2
import numpy as np

from src.rig.base import Frame, RigError

log = logging.getLogger(__name__)

BACKENDS = {
    "any": cv2.CAP_ANY,
    "v4l2": cv2.CAP_V4L2,
    "dshow": cv2.CAP_DSHOW,
    "msmf": cv2.CAP_MSMF,
    "avfoundation": cv2.CAP_AVFOUNDATION,
}


class CameraError(RigError):
    """The camera is missing, refuses the configured mode, or returned no frame."""


class FrameSource(Protocol):
    """What the hardware rig captures from: the real camera, or the emulated rig's renderer."""

    def capture(self, volts: np.ndarray, frames: int = 1) -> Frame:
        """The robot now, as the mean of `frames` camera frames."""
        ...

    def close(self) -> None: ...


def parse_device(device: int | str) -> int | str:
    """A camera index (0, "0") or a device path / video file / stream URL."""
    if isinstance(device, bool):
        raise CameraError(f"camera device {device!r}: expected an index or a path")
    if isinstance(device, int):
        return device
    text = str(device).strip()
    return int(text) if text.isdigit() else text


class OpenCVCamera:
    """An OpenCV `VideoCapture` opened at a fixed size; `read()` returns a fresh RGB image.

    The constructor reads one frame, so a missing or silent camera fails here, before the rig
    touches the serial port.
    """

    def __init__(self, device: int | str = 0, width: int = 1920, height: int = 1080, *,
                 fourcc: str | None = "MJPG", backend: str = "any", flush_frames: int = 5,
                 require_size: bool = True, opener=cv2.VideoCapture) -> None:
        self.device = parse_device(device)
        self.width, self.height = int(width), int(height)
        self.flush_frames = int(flush_frames)
        if self.flush_frames < 0:
            raise CameraError(f"camera {self.device!r}: flush_frames must be >= 0, got {flush_frames}")
        if backend not in BACKENDS:
            raise CameraError(f"camera {self.device!r}: unknown backend {backend!r} "
                              f"(one of {sorted(BACKENDS)})")
        self._cap = opener(self.device, BACKENDS[backend])
        if self._cap is None or not self._cap.isOpened():
            raise CameraError(
                f"camera {self.device!r}: cannot open it (not connected, wrong index or path, or in use "
                f"by another program); set rig.camera.device, e.g. rig.camera.device=1 or /dev/video2"
            )
        try:
            # FOURCC before the size: V4L2 offers 1080p at full rate only as MJPG on a C920.
            if fourcc:
                self._cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
            self._cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
            self._cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
            self._cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # a hint; not every backend honours it
            image = self._read_one("the first frame")
            h, w = image.shape[:2]
            if (w, h) != (self.width, self.height):
                msg = (f"camera {self.device!r}: delivers {w}x{h}, configured {self.width}x{self.height} "
                       f"(rig.camera.width/height)")
                if require_size:
                    raise CameraError(msg + "; the camera does not support that mode")
                log.warning("%s; using %dx%d", msg, w, h)
        except BaseException:
            self._cap.release()
            raise

    @classmethod
    def from_config(cls, cfg: dict) -> OpenCVCamera:
        """From the `camera:` section of conf/rig/hardware.yaml."""
        return cls(cfg["device"], cfg["width"], cfg["height"], fourcc=cfg.get("fourcc"),
                   backend=cfg.get("backend", "any"), flush_frames=cfg.get("flush_frames", 5),
                   require_size=cfg.get("require_size", True))

    def _read_one(self, what: str) -> np.ndarray:
        ok, image = self._cap.read()
        if not ok or image is None or image.size == 0:
            raise CameraError(f"camera {self.device!r}: returned no frame ({what}); check the cable and "
                              f"that no other program holds the camera")
        return image

    def read(self, frames: int = 1) -> np.ndarray:
        """Drop the queued frames, then return the mean of the next `frames` as an HxWx3 uint8 RGB image."""
        for i in range(self.flush_frames):
            if not self._cap.grab():
                raise CameraError(f"camera {self.device!r}: returned no frame (flushing frame {i + 1} "
                                  f"of {self.flush_frames})")
        image = self._read_one("after flushing")
        if frames > 1:  # the robot is at rest: averaging only lowers the sensor noise, by √frames
            total = image.astype(np.float32)
            for i in range(1, frames):
                more = self._read_one(f"frame {i + 1} of {frames} to average")
                if more.shape != image.shape:
                    raise CameraError(f"camera {self.device!r}: frame {i + 1} of {frames} is {more.shape}, "
                                      f"the first was {image.shape}")
                total += more
            image = np.rint(total / frames).astype(np.uint8)
        if image.ndim == 2:
            return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)

    def capture(self, volts: np.ndarray, frames: int = 1) -> Frame:
        return Frame(image=self.read(frames), volts=volts)

    def close(self) -> None:
        self._cap.release()
