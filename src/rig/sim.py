"""The simulated rig: MuJoCo physics, a static equilibrium solve, headless rendering, ground truth.

    python -m src.rig.sim calibrate      # one JSON object of calibration figures on stdout
    python -m src.rig.sim render OUT.png [--modules 5] [--volts v1 v2 ...]
"""

from __future__ import annotations

import os
import sys

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small dense solves: threads only cost

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from src.data.atomic import WriteError, require_folder, write_image  # noqa: E402
from src.rig.base import Frame, Rig, RigError  # noqa: E402
from src.rig.feedback import feedback_affine_matrix  # noqa: E402
from src.rig.sim_model import build_mjcf  # noqa: E402


class SimRig(Rig):
    """MuJoCo robot of `n_modules` modules; `rig_cfg` is the composed `conf/rig/sim.yaml`."""

    def __init__(self, rig_cfg: dict, n_modules: int) -> None:
        super().__init__(n_modules, float(rig_cfg["v_max"]), rig_cfg.get("frames_per_capture", 1))
        self.cfg = rig_cfg
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(rig_cfg, n_modules))
        self.data = mujoco.MjData(self.model)
        self.k = int(rig_cfg["robot"]["segments_per_module"])
        cam = rig_cfg["camera"]
        self.width, self.height = int(cam["width"]), int(cam["height"])
        self.cameras = ["front"] + (["side"] if cam.get("side_view") else [])
        self._renderer: mujoco.Renderer | None = None
        self._geom_code = np.zeros(self.model.ngeom + 1, np.uint8)  # index -1 (nothing) -> 0
        for g in range(self.model.ngeom):
            name = mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
            if name.startswith("g") and "_" in name:
                self._geom_code[g] = int(name[1 : name.index("_")])
        self._base_light = (self.model.light_diffuse.copy(), self.model.vis.headlight.diffuse.copy(),
                            self.model.vis.headlight.ambient.copy())
        self.set_light_gain(float(rig_cfg["scene"]["light_gain"]))
        self.reseed(int(rig_cfg["scene"]["noise_seed"]))
        self._segment_body = [
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"m{m}s{s}")
            for m in range(n_modules) for s in range(self.k)
        ]
        self._end_sites = [
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, f"end{m}") for m in range(n_modules)
        ]
        mujoco.mj_forward(self.model, self.data)

    # --- Rig ---------------------------------------------------------------------------------
    def _send(self, volts: np.ndarray) -> None:
        self.data.ctrl[:] = volts.reshape(-1)

    def settle(self) -> None:
        if self.cfg["physics"]["solver"] == "transient":
            self.solve_transient()
        else:
            self.solve_static()

    def capture(self) -> Frame:
        return self.capture_mean(self.frames_per_capture)

    def capture_mean(self, frames: int) -> Frame:
        """The mean of `frames` camera frames of the robot at rest, rendered once (see `_feedback`)."""
        images, label_maps = {}, {}
        for cam in self.cameras:
            rgb, lab = self._render(cam)
            images[cam], label_maps[cam] = self._feedback(rgb, lab, self._noise[cam], frames)
        return Frame(
            image=images["front"],
            volts=self.volts.copy(),
            labels=label_maps["front"],
            backbone_mm=self.backbone_mm(),
            views={c: images[c] for c in self.cameras[1:]},
            view_labels={c: label_maps[c] for c in self.cameras[1:]},
        )

    def _close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- physics -----------------------------------------------------------------------------
    def _residual(self, q: np.ndarray) -> np.ndarray:
        m, d = self.model, self.data
        d.qpos[:] = q
        d.qvel[:] = 0
        mujoco.mj_fwdPosition(m, d)
        mujoco.mj_fwdVelocity(m, d)
        mujoco.mj_fwdActuation(m, d)
        return d.qfrc_passive + d.qfrc_actuator - d.qfrc_bias

    def solve_static(self, tol: float = 1e-9, max_iter: int = 40) -> int:
        """Newton on the force balance from rest; returns the iteration count.

        Starting from rest (not the last pose) makes a capture a pure function of its voltages,
        which is what lets an interrupted capture resume with identical samples.
        """
        nv = self.model.nv
        q = np.zeros(nv)
        r = self._residual(q)
        h = 1e-7
        for it in range(1, max_iter + 1):  # noqa: B007 (returned)
            jac = np.empty((nv, nv))
            for j in range(nv):
                qh = q.copy()
                qh[j] += h
                jac[:, j] = (self._residual(qh) - r) / h
            dq = np.linalg.solve(jac, -r)
            step, norm0 = 1.0, np.linalg.norm(r)
            while True:  # backtracking keeps Newton from overshooting past the force-limit kinks
                q_new = q + step * dq
                r_new = self._residual(q_new)
                if np.linalg.norm(r_new) < norm0 or step < 1e-3:
                    break
                step *= 0.5
            q, r = q_new, r_new
            if np.max(np.abs(step * dq)) < tol:
                break
        else:
            raise RigError(f"static solve did not converge in {max_iter} iterations (|r|={np.linalg.norm(r):.3g})")
        self.data.qpos[:] = q
        self.data.qvel[:] = 0
        mujoco.mj_forward(self.model, self.data)
        return it

    def solve_transient(self) -> None:
        """Time-step the dynamics from the current state (oscillation and damping included)."""
        n = int(round(self.cfg["physics"]["transient_s"] / self.model.opt.timestep))
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def backbone_mm(self) -> np.ndarray:
        """Backbone from the base through every segment joint to the tip, world mm."""
        pts = [self.data.xpos[self._segment_body[0]]]
        pts += [self.data.xpos[b] for b in self._segment_body[1:]]
        pts.append(self.data.site_xpos[self._end_sites[-1]])
        return np.array(pts) * 1000.0

    def module_ends_mm(self) -> np.ndarray:
        """(n_modules, 3) centre of each module's bottom plate, world mm."""
        return self.data.site_xpos[self._end_sites] * 1000.0

    def plate_normal(self, module: int) -> np.ndarray:
        """Unit normal (world) of `module`'s bottom plate: the base axis of the module below it."""
        body = self._segment_body[module * self.k + self.k - 1]
        return self.data.xmat[body].reshape(3, 3)[:, 2].copy()

    def bend_deg(self, module: int | None = None) -> float:
        """Angle between the base axis and the bottom-plate normal of `module` (default: the tip)."""
        z_axis = self.plate_normal(self.n_modules - 1 if module is None else module)
        return float(np.degrees(np.arccos(np.clip(z_axis[2], -1.0, 1.0))))

    # --- rendering ---------------------------------------------------------------------------
    def set_light_gain(self, gain: float) -> None:
        diffuse, head_diffuse, head_ambient = self._base_light
        self.model.light_diffuse[:] = diffuse * gain
        self.model.vis.headlight.diffuse[:] = head_diffuse * gain
        self.model.vis.headlight.ambient[:] = head_ambient * gain

    def _render(self, camera: str) -> tuple[np.ndarray, np.ndarray]:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        r = self._renderer
        r.update_scene(self.data, camera)
        rgb = r.render().copy()
        r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera)
            seg = r.render()
        finally:
            r.disable_segmentation_rendering()
        geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
        return rgb, self._geom_code[geom]

    def _feedback(self, rgb: np.ndarray, lab: np.ndarray, rng: np.random.Generator,
                  frames: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """What the controller's camera delivers: the affine perturbation, then sensor noise.

        The render of a still scene is exact, so the mean of `frames` frames differs from one frame only
        in its noise: Gaussian with σ/√frames, drawn once (the per-frame 8-bit rounding is not modelled).
        """
        aff = self.cfg["scene"].get("feedback_affine")
        if aff:
            mat = feedback_affine_matrix(aff, self.width, self.height)
            rgb = cv2.warpAffine(rgb, mat, (self.width, self.height), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REPLICATE)
            lab = cv2.warpAffine(lab, mat, (self.width, self.height), flags=cv2.INTER_NEAREST,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        sigma = float(self.cfg["scene"]["noise_std"]) * 255.0 / math.sqrt(frames)
        if sigma > 0:
            noisy = rgb.astype(np.float32) + np.float32(sigma) * rng.standard_normal(rgb.shape, np.float32)
            rgb = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
        return rgb, lab

    def reseed(self, seed: int | list[int]) -> None:
        """Restart the sensor-noise streams (captures seed them per sample so resumes are identical).

        Each camera has its own stream, so turning the side camera on leaves every front image as it was.
        """
        words = [seed] if isinstance(seed, int) else list(seed)
        self._noise = {"front": np.random.default_rng(seed), "side": np.random.default_rng([*words, 1])}


# --- calibration ------------------------------------------------------------------------------
def calibrate(rig_cfg: dict) -> dict:
    """The figures that tie the sim to the paper's robot (SPEC §2)."""
    def settled(n: int, volts: list, payload: float = 0.0, gravity: bool = True) -> SimRig:
        cfg = _with(rig_cfg, physics={"payload_kg": payload, "gravity": gravity})
        rig = SimRig(cfg, n)
        rig.apply(volts)
        rig.settle()
        return rig

    one_bend = settled(1, [5, 0, 0], gravity=False)
    all_on = settled(1, [5, 5, 5], gravity=False)
    length0 = rig_cfg["robot"]["module_length_mm"]
    shortening = 1.0 - abs(all_on.module_ends_mm()[0, 2] - all_on.backbone_mm()[0, 2]) / length0
    five = [[5, 0, 0]] * 5
    free = settled(5, five)
    loaded = settled(5, five, payload=0.5)
    tip_shift = float(np.linalg.norm(free.module_ends_mm()[-1] - loaded.module_ends_mm()[-1]))

    free.capture()  # the first render creates the GL context
    t0 = time.perf_counter()
    n_frames = 20
    for _ in range(n_frames):
        frame = free.capture()
    render_ms = (time.perf_counter() - t0) / n_frames * 1000.0
    t0 = time.perf_counter()
    for _ in range(5):
        free.solve_static()
    solve_ms = (time.perf_counter() - t0) / 5 * 1000.0
    return {
        "bend_deg_1module_5V": round(one_bend.bend_deg(), 2),
        "shortening_frac_1module_all_5V": round(float(shortening), 4),
        "bend_deg_total_5modules_5V": round(free.bend_deg(), 2),
        "bend_deg_total_5modules_5V_payload": round(loaded.bend_deg(), 2),
        "tip_shift_mm_payload_5modules": round(tip_shift, 1),
        "render_ms_per_frame": round(render_ms, 1),
        "static_solve_ms_5modules": round(solve_ms, 1),
        "mean_intensity_5modules": round(float(frame.image.mean()), 2),  # the paper's room: 137.65
        "image_size": [free.width, free.height],
        "camera_views": free.cameras,
    }


def _with(cfg: dict, **sections: dict) -> dict:
    """A copy of `cfg` with some keys of some sections replaced."""
    out = {k: (dict(v) if isinstance(v, dict) else v) for k, v in cfg.items()}
    for name, values in sections.items():
        out[name] = {**out[name], **values}
    return out


def main(argv: list[str] | None = None) -> int:
    from src.config import load_rig_config

    ap = argparse.ArgumentParser(prog="python -m src.rig.sim", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rig", default="sim", help="config under conf/rig/ (default: sim)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="Hydra-style overrides of the rig config, e.g. camera.side_view=true")
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("calibrate", help="print the calibration figures as JSON")
    rp = sub.add_parser("render", help="render one pose to a PNG (with a label overlay beside it)")
    rp.add_argument("out")
    rp.add_argument("--modules", type=int, default=5)
    rp.add_argument("--volts", type=float, nargs="*", default=None,
                    help="3 per module (L C R ...); default: a twisted demo pose")
    args = ap.parse_args(argv)
    cfg = load_rig_config(args.rig, args.set)
    if args.cmd == "calibrate":
        print(json.dumps(calibrate(cfg), indent=2))
        return 0
    out = Path(args.out)
    try:
        require_folder(out)  # before the render: a typo in the folder costs no minute of MuJoCo
    except WriteError as e:
        print(f"render: {e}", file=sys.stderr)
        return 2
    if args.volts == []:  # `--volts` with no values is not the demo pose
        print("render: --volts given without values (3 per module, or leave it out for the demo pose)",
              file=sys.stderr)
        return 2
    volts = args.volts or [v for m in range(args.modules) for v in ([4, 0, 1], [0, 1, 4])[m % 2]]
    with SimRig(cfg, args.modules) as rig:
        frame = rig.step(volts)
    try:
        save_overview(out, frame)
    except WriteError as e:
        print(f"render: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


def save_overview(path: str | Path, frame: Frame) -> None:
    """The image beside a colour rendering of its label map (what a screenshot should show), in the format the
    suffix names; a failed write raises `WriteError` naming `path`."""
    from src.rig.overlay import label_colors

    panels = [frame.image, label_colors(frame.labels)]
    for name, img in frame.views.items():
        panels += [img, label_colors(frame.view_labels[name])]
    write_image(path, np.concatenate(panels, axis=1))


if __name__ == "__main__":
    sys.exit(main())
