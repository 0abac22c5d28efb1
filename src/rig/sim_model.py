"""MJCF for the simulated robot: N modules hanging from a frame, viewed by a front camera.

World frame: z up, the base plate of the robot at z = BASE_Z, the front camera on −y looking +y,
so image right is +x. Each module is a chain of rigid segments (hinge x, hinge y, slide z; twist
locked). Each muscle is a spatial tendon through one site per segment at its triangle corner,
starting on the parent body so that the first joint has a moment arm, pulled by an affine
actuator whose force falls linearly to zero at maximum contraction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from src.core import labels as L

BASE_Z = 1.2  # m
# Corner angles (deg, from +x): left and right in front, the center muscle behind, as the camera sees.
CORNER_DEG = (210.0, 90.0, 330.0)
MUSCLE_RGBA = "0.86 0.55 0.30 1"
PLATE_RGBA = "0.12 0.12 0.14 1"
CLOTH_RGBA = "0.93 0.93 0.91 1"


@dataclass(frozen=True)
class ModuleParams:
    """Physical parameters of one module after manufacturing variability."""

    k_bend: float
    k_axial: float
    force: tuple[float, float, float]  # per muscle, N


def module_params(robot: dict, n_modules: int) -> list[ModuleParams]:
    """Seeded per-module spread; module i's draw does not depend on how many modules follow it."""
    var = robot["variability"]
    out = []
    for i in range(n_modules):
        rng = np.random.default_rng([int(var["seed"]), i])
        ks, kf = float(var["stiffness_rel_std"]), float(var["force_rel_std"])
        z = rng.standard_normal(5)
        out.append(
            ModuleParams(
                k_bend=robot["k_bend_nm_per_rad"] * (1 + ks * z[0]),
                k_axial=robot["k_axial_n_per_m"] * (1 + ks * z[1]),
                force=tuple(float(robot["muscle_force_n"] * (1 + kf * zi)) for zi in z[2:5]),
            )
        )
    return out


def corners(radius_m: float) -> list[tuple[float, float]]:
    return [
        (radius_m * math.cos(math.radians(a)), radius_m * math.sin(math.radians(a)))
        for a in CORNER_DEG
    ]


def _f(*xs: float) -> str:
    return " ".join(f"{x:.6g}" for x in xs)


@dataclass(frozen=True)
class _Geometry:
    """Lengths of the robot in metres, derived once from the `robot:` config."""

    k: int  # segments per module
    seg: float  # segment length
    rm: float  # muscle radius
    tp: float  # plate thickness
    seg_mass: float
    cxy: list[tuple[float, float]]  # muscle corners
    plate: list[tuple[float, float]]  # plate vertices

    @classmethod
    def of(cls, robot: dict) -> _Geometry:
        k = int(robot["segments_per_module"])
        return cls(
            k=k,
            seg=robot["module_length_mm"] / 1000.0 / k,
            rm=robot["muscle_radius_mm"] / 1000.0,
            tp=robot["plate_thickness_mm"] / 1000.0,
            seg_mass=robot["module_mass_kg"] / k,
            cxy=corners(robot["corner_radius_mm"] / 1000.0),
            plate=corners(robot["plate_radius_mm"] / 1000.0),
        )


def _plate_asset(g: _Geometry) -> str:
    plate_mesh = " ".join(_f(x, y, z) for z in (g.tp / 2, -g.tp / 2) for x, y in g.plate)
    return f'<mesh name="plate" vertex="{plate_mesh}"/>'


def _muscle_geoms(g: _Geometry, m: int, s: int) -> str:
    out = []
    for c, (x, y) in enumerate(g.cxy):
        code = L.muscle_code(m, c)
        # Flush with the plate faces at the module ends; spheres fill the bend wedges inside.
        z0 = -g.tp / 2 if s == 0 else 0.0
        z1 = -g.seg + g.tp / 2 if s == g.k - 1 else -g.seg
        out.append(
            f'<geom name="g{code}_s{s}" type="cylinder" fromto="{_f(x, y, z0, x, y, z1)}" '
            f'size="{g.rm:.6g}" rgba="{MUSCLE_RGBA}"/>'
        )
        if s > 0:
            out.append(
                f'<geom name="g{code}_j{s}" type="sphere" pos="{_f(x, y, 0)}" size="{g.rm:.6g}" '
                f'rgba="{MUSCLE_RGBA}"/>'
            )
    return "".join(out)


def _sites(g: _Geometry, m: int, s: int) -> str:
    return "".join(
        f'<site name="m{m}s{s}c{c}" pos="{_f(x, y, -g.seg)}" size="0.003"/>'
        for c, (x, y) in enumerate(g.cxy)
    )


def _module_body(g: _Geometry, robot: dict, p: ModuleParams, m: int) -> tuple[str, str]:
    """Module m's nested segment bodies: the opening tags with their contents, and the closing tags."""
    seg = g.seg
    kb, ka = p.k_bend * g.k, p.k_axial * g.k  # k springs in series give the module stiffness
    db, da = robot["damping_bend"], robot["damping_axial"]
    opened, closed = [], []
    for s in range(g.k):
        pos = "0 0 0" if (m == 0 and s == 0) else _f(0, 0, -seg)
        body = [
            f'<body name="m{m}s{s}" pos="{pos}">',
            f'<joint name="m{m}s{s}_bx" type="hinge" axis="1 0 0" stiffness="{kb:.6g}" damping="{db}"/>',
            f'<joint name="m{m}s{s}_by" type="hinge" axis="0 1 0" stiffness="{kb:.6g}" damping="{db}"/>',
            f'<joint name="m{m}s{s}_z" type="slide" axis="0 0 1" stiffness="{ka:.6g}" damping="{da}"/>',
            f'<inertial pos="{_f(0, 0, -seg / 2)}" mass="{g.seg_mass:.6g}" diaginertia="2e-4 2e-4 2e-4"/>',
            _muscle_geoms(g, m, s),
            _sites(g, m, s),
        ]
        if s == g.k - 1:
            body.append(
                f'<geom name="g{L.PLATE + m}_plate" type="mesh" mesh="plate" pos="{_f(0, 0, -seg)}" '
                f'rgba="{PLATE_RGBA}"/>'
            )
            body.append(f'<site name="end{m}" pos="{_f(0, 0, -seg)}" size="0.003"/>')
        opened.append("".join(body))
        closed.append("</body>")
    return "".join(opened), "".join(closed)


def _payload(g: _Geometry, payload_kg: float) -> str:
    if payload_kg <= 0:
        return ""
    return (
        f'<body name="payload" pos="{_f(0, 0, -g.seg - g.tp / 2)}">'
        f'<inertial pos="0 0 -0.04" mass="{payload_kg:.6g}" diaginertia="1e-4 1e-4 1e-4"/>'
        f'<geom name="g{L.PAYLOAD}_payload" type="cylinder" fromto="0 0 -0.01 0 0 -0.07" size="0.03" '
        f'rgba="0.45 0.47 0.5 1"/></body>'
    )


def _chain(g: _Geometry, robot: dict, params: list[ModuleParams], payload_kg: float) -> str:
    """The base sites and every module, module m+1 hanging from the last segment of module m."""
    opened, closed = [], []
    for m, p in enumerate(params):
        o, c = _module_body(g, robot, p, m)
        opened.append(o)
        closed.insert(0, c)
    base_sites = "".join(
        f'<site name="base_c{c}" pos="{_f(x, y, 0)}" size="0.003"/>' for c, (x, y) in enumerate(g.cxy)
    )
    return base_sites + "".join(opened) + _payload(g, payload_kg) + "".join(closed)


def _muscles(g: _Geometry, params: list[ModuleParams], robot: dict, v_max: float) -> tuple[str, str]:
    """The tendon of every muscle and the actuator that pulls it."""
    eps = robot["max_contraction"]
    tendons, actuators = [], []
    for m, p in enumerate(params):
        for c in range(3):
            first = f"base_c{c}" if m == 0 else f"m{m - 1}s{g.k - 1}c{c}"
            path = "".join(f'<site site="{n}"/>' for n in [first] + [f"m{m}s{s}c{c}" for s in range(g.k)])
            name = f"m{m}{'LCR'[c]}"
            tendons.append(f'<spatial name="{name}" width="0.002">{path}</spatial>')
            rest = g.k * g.seg
            f0 = p.force[c]
            # force = ctrl * (g0 + g1*L): pull F0*(V/Vmax) at rest length, zero at (1-eps)*rest.
            g1 = -f0 / (v_max * rest * eps)
            g0 = -g1 * rest * (1 - eps)
            actuators.append(
                f'<general name="{name}" tendon="{name}" gaintype="affine" gainprm="{_f(g0, g1, 0)}" '
                f'biastype="none" ctrllimited="true" ctrlrange="0 {v_max:g}" '
                f'forcelimited="true" forcerange="{_f(-4 * f0, 0)}"/>'
            )
    return "".join(tendons), "".join(actuators)


def _side_camera(cam: dict) -> str:
    if not cam.get("side_view"):
        return ""
    look_z = BASE_Z - cam["center_below_base_m"]
    return (f'<camera name="side" pos="{_f(cam["distance_m"], 0, look_z)}" xyaxes="0 1 0 0 0 1" '
            f'fovy="{cam["fovy_deg"]}"/>')


def _obstacle(scene: dict) -> str:
    if not scene.get("obstacle"):
        return ""
    ob = scene["obstacle"]
    pos = np.asarray(ob["pos_mm"], float) / 1000.0 + np.array([0, 0, BASE_Z])
    size = np.asarray(ob["size_mm"], float) / 2000.0
    return (
        f'<geom name="g{L.OBSTACLE}_obstacle" type="box" pos="{_f(*pos)}" size="{_f(*size)}" '
        f'rgba="{ob.get("rgba", "0.25 0.42 0.7 1")}"/>'
    )


def _base_tilt(robot: dict) -> str:
    # A tilted base shows a single module the way a module deep in a chain sees its base (tilted in depth by
    # the bends above it): robot.base_pitch_deg > 0 swings the free end away from the camera. The mount box
    # stays level (tilted with the base, its face would hide the module's top). Absent or 0: the level frame.
    pitch = float(robot.get("base_pitch_deg", 0.0))
    return f' euler="{_f(math.radians(pitch), 0, 0)}"' if pitch else ""


def build_mjcf(rig_cfg: dict, n_modules: int) -> str:
    """The MJCF text of the robot, scene and cameras for this rig configuration."""
    robot, physics, cam, scene = rig_cfg["robot"], rig_cfg["physics"], rig_cfg["camera"], rig_cfg["scene"]
    g = _Geometry.of(robot)
    params = module_params(robot, n_modules)
    chain = _chain(g, robot, params, physics["payload_kg"])
    tendons, actuators = _muscles(g, params, robot, rig_cfg["v_max"])
    look_z = BASE_Z - cam["center_below_base_m"]
    gravity = "0 0 -9.81" if physics["gravity"] else "0 0 0"
    off = max(int(cam["width"]), int(cam["height"]))
    return f"""
<mujoco model="modular_soft_robot_{n_modules}">
  <compiler angle="radian"/>
  <option timestep="{physics["timestep_s"]}" gravity="{gravity}" integrator="implicitfast">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="{off}" offheight="{off}"/>
    <headlight ambient="0.16 0.16 0.16" diffuse="0.128 0.128 0.128" specular="0 0 0"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>{_plate_asset(g)}</asset>
  <worldbody>
    <light name="key" directional="true" pos="0 -2 3" dir="0 0.8 -0.6" diffuse="0.24 0.24 0.24" castshadow="false"/>
    <light name="fill" directional="true" pos="1 -2 1" dir="-0.3 1 0" diffuse="0.064 0.064 0.064" castshadow="false"/>
    <geom name="cloth" type="box" pos="{_f(0, 0.6, BASE_Z - 0.5)}" size="3 0.01 3" rgba="{CLOTH_RGBA}"/>
    <geom name="cloth_side" type="box" pos="{_f(-0.6, 0, BASE_Z - 0.5)}" size="0.01 3 3" rgba="{CLOTH_RGBA}"/>
    <geom name="g{L.MOUNT}_mount" type="box" pos="{_f(0, 0, BASE_Z + 0.03)}" size="0.09 0.07 0.025"
          rgba="0.55 0.56 0.58 1"/>
    <camera name="front" pos="{_f(0, -cam["distance_m"], look_z)}" xyaxes="1 0 0 0 0 1" fovy="{cam["fovy_deg"]}"/>
    {_side_camera(cam)}
    {_obstacle(scene)}
    <body name="base" pos="{_f(0, 0, BASE_Z)}"{_base_tilt(robot)}>{chain}</body>
  </worldbody>
  <tendon>{tendons}</tendon>
  <actuator>{actuators}</actuator>
</mujoco>
"""
