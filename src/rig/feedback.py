"""The feedback-affine perturbation (SPEC §5): the image the controller gets, rotated and shifted.

The sim's camera applies it at render time; for a camera that cannot (rig=hardware) `WarpedFeedback` applies
it in software. One matrix serves both, so the two agree to the pixel.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from src.rig.base import Frame, Rig


def feedback_affine_matrix(aff: dict, width: int, height: int) -> np.ndarray:
    """Rotation about the image centre plus translation, given at `ref_width_px` and scaled."""
    scale = width / float(aff.get("ref_width_px", 1920))
    mat = cv2.getRotationMatrix2D((width / 2.0, height / 2.0), float(aff["rot_deg"]), 1.0)
    mat[0, 2] += float(aff["tx_px"]) * scale
    mat[1, 2] += float(aff["ty_px"]) * scale
    return mat


def warp_frame(frame: Frame, affine: dict) -> Frame:
    """`frame` as a camera under the feedback affine shows it (image and, when present, labels)."""
    h, w = frame.image.shape[:2]
    mat = feedback_affine_matrix(affine, w, h)
    image = cv2.warpAffine(frame.image, mat, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    labels = None if frame.labels is None else cv2.warpAffine(
        frame.labels, mat, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return dataclasses.replace(frame, image=image, labels=labels)


class WarpedFeedback(Rig):
    """The feedback-affine perturbation in software, for a camera that cannot do it (rig=hardware)."""

    def __init__(self, inner: Rig, affine: dict) -> None:
        super().__init__(inner.n_modules, inner.v_max, inner.frames_per_capture)  # the inner rig averages
        self.inner, self.affine = inner, affine

    def _send(self, volts: np.ndarray) -> None:
        self.inner.apply(volts)

    def settle(self) -> None:
        self.inner.settle()

    def capture(self) -> Frame:
        return warp_frame(self.inner.capture(), self.affine)

    def reseed(self, seed: int | list[int]) -> None:
        self.inner.reseed(seed)
