"""The Shadow Hand as a `mujoco.MjSpec`, with the 20 tactile pads of the glove.

The kinematic model, meshes, actuators and distal tendon couplings come from the
Shadow Hand MJCF that ships inside the `gymnasium-robotics` wheel (OpenAI's model,
Apache-2.0; its LICENSE.md sits next to the XML files). We only read those files; the
gymnasium-robotics environment classes are not used.

Tactile layout (observation order) is the glove's 4x5 grid flattened row-major::

    row 0  distal    : little, ring, middle, index, thumb
    row 1  middle    : little, ring, middle, index, thumb
    row 2  proximal  : little, ring, middle, index, thumb
    row 3  knuckles  : little, ring, middle, index,  palm

Each pad is a thin collision geom on the palmar side of its link plus a slightly larger
box site carrying a MuJoCo ``touch`` sensor (normal force of contacts inside the site).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

JOINT_NAMES = (
    "WRJ1", "WRJ0",
    "FFJ3", "FFJ2", "FFJ1", "FFJ0",
    "MFJ3", "MFJ2", "MFJ1", "MFJ0",
    "RFJ3", "RFJ2", "RFJ1", "RFJ0",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
)
"""The 24 hand joints in qpos order."""

ACTUATOR_NAMES = (
    "A_WRJ1", "A_WRJ0", "A_FFJ3", "A_FFJ2", "A_FFJ1", "A_MFJ3", "A_MFJ2", "A_MFJ1",
    "A_RFJ3", "A_RFJ2", "A_RFJ1", "A_LFJ4", "A_LFJ3", "A_LFJ2", "A_LFJ1",
    "A_THJ4", "A_THJ3", "A_THJ2", "A_THJ1", "A_THJ0",
)
"""The 20 position actuators in the benchmark's action order."""

COUPLING_TENDONS = ("T_FFJ1c", "T_MFJ1c", "T_RFJ1c", "T_LFJ1c")
FINGERTIP_BODIES = ("ffdistal", "mfdistal", "rfdistal", "lfdistal", "thdistal")

PAD_RGBA = (1.0, 0.16355, 0.16355, 1.0)
HAND_RGBA = (0.16355, 0.16355, 0.16355, 1.0)


@dataclass(frozen=True)
class PadSpec:
    name: str
    body: str
    type: str  # "capsule" or "box"
    pos: tuple[float, float, float]
    size: tuple[float, ...]  # capsule: (radius, half-length); box: half sizes
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)


_R = -1.5708  # pads lying in the palm plane are rotated so their thin axis is local y
PADS: tuple[PadSpec, ...] = (
    # distal row: little, ring, middle, index, thumb
    PadSpec("distal_little", "lfdistal", "capsule", (0, -0.003, 0.018), (0.006, 0.004)),
    PadSpec("distal_ring", "rfdistal", "capsule", (0, -0.003, 0.018), (0.006, 0.004)),
    PadSpec("distal_middle", "mfdistal", "capsule", (0, -0.003, 0.018), (0.006, 0.004)),
    PadSpec("distal_index", "ffdistal", "capsule", (0, -0.003, 0.018), (0.006, 0.004)),
    PadSpec("distal_thumb", "thdistal", "capsule", (-0.003, 0, 0.02), (0.008, 0.0035)),
    # middle row
    PadSpec("middle_little", "lfmiddle", "capsule", (0, -0.003, 0.012), (0.007, 0.006)),
    PadSpec("middle_ring", "rfmiddle", "capsule", (0, -0.003, 0.012), (0.007, 0.006)),
    PadSpec("middle_middle", "mfmiddle", "capsule", (0, -0.003, 0.012), (0.007, 0.006)),
    PadSpec("middle_index", "ffmiddle", "capsule", (0, -0.003, 0.012), (0.007, 0.006)),
    PadSpec("middle_thumb", "thmiddle", "capsule", (-0.006, 0, 0.015), (0.007, 0.006)),
    # proximal row
    PadSpec("proximal_little", "lfproximal", "capsule", (0, -0.005, 0.02), (0.007, 0.006)),
    PadSpec("proximal_ring", "rfproximal", "capsule", (0, -0.005, 0.02), (0.007, 0.006)),
    PadSpec("proximal_middle", "mfproximal", "capsule", (0, -0.005, 0.02), (0.007, 0.006)),
    PadSpec("proximal_index", "ffproximal", "capsule", (0, -0.005, 0.02), (0.007, 0.006)),
    PadSpec("proximal_thumb", "thproximal", "capsule", (0, -0.008, 0.02), (0.007, 0.006)),
    # knuckles (little on its metacarpal) and palm
    PadSpec("knuckle_little", "lfmetacarpal", "box", (-0.016, -0.01, 0.023), (0.005, 0.005, 0.002), (_R, 0, 0)),
    PadSpec("knuckle_ring", "palm", "box", (-0.011, -0.01, 0.075), (0.005, 0.005, 0.002), (_R, 0, 0)),
    PadSpec("knuckle_middle", "palm", "box", (0.011, -0.01, 0.079), (0.005, 0.005, 0.002), (_R, 0, 0)),
    PadSpec("knuckle_index", "palm", "box", (0.033, -0.01, 0.075), (0.005, 0.005, 0.002), (_R, 0, 0)),
    PadSpec("palm", "palm", "box", (-0.02, -0.012, 0.04), (0.008, 0.008, 0.002), (_R, 0, 0)),
)
PAD_NAMES = tuple(p.name for p in PADS)
NUM_PADS = len(PADS)
SITE_MARGIN = 0.0015  # the touch site is this much larger than its pad on every side


def asset_dir() -> str:
    """Folder of the Shadow Hand MJCF inside the installed gymnasium-robotics wheel."""
    import importlib.util

    found = importlib.util.find_spec("gymnasium_robotics")  # located, not imported (its import is slow and noisy)
    if found is None or not found.submodule_search_locations:
        raise ImportError(
            "gymnasium-robotics is needed for the Shadow Hand assets: pip install gymnasium-robotics"
        )
    path = os.path.join(list(found.submodule_search_locations)[0], "envs", "assets", "hand")
    if not os.path.isfile(os.path.join(path, "reach.xml")):
        raise FileNotFoundError(f"Shadow Hand assets not found in {path}; reinstall gymnasium-robotics")
    return path


def _euler_to_quat(euler) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_euler2Quat(quat, np.asarray(euler, dtype=float), "xyz")
    return quat


def hand_spec(with_pads: bool = True) -> mujoco.MjSpec:
    """A fresh spec of one Shadow Hand (prefix ``robot0:``), mounted at the origin.

    The mount body points the forearm along +z of its frame, with the palm's normal along
    the frame's -y; callers place it by attaching it to a frame (see `attach_hand`).
    """
    spec = mujoco.MjSpec.from_file(os.path.join(asset_dir(), "reach.xml"))
    # Drop the reach task's floor, targets, light and stock sensors.
    for geom in list(spec.geoms):
        if geom.name == "floor0":
            spec.delete(geom)
    floor_body = spec.body("floor0")
    if floor_body is not None:
        spec.delete(floor_body)
    for light in list(spec.lights):
        spec.delete(light)
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    # Keep the parent's solver and size settings when attached (silences attach conflicts).
    spec.option.iterations = 100
    for field in ("njmax", "nconmax", "nuser_jnt", "nuser_site", "nuser_tendon", "nuser_actuator", "nuser_sensor"):
        setattr(spec, field, -1)
    mount = spec.body("robot0:hand mount")
    mount.pos = [0, 0, 0]
    mount.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
    mount.quat = [1, 0, 0, 0]
    # Coupling tendons as in the benchmark (damping 0.1); their +-0.001 range stays a limit constraint.
    for name in COUPLING_TENDONS:
        tendon = spec.tendon("robot0:" + name)
        tendon.damping = [0.1, 0.0, 0.0]
    for geom in spec.geoms:
        if geom.classname.name == "robot0:D_Vizual":
            geom.rgba = HAND_RGBA
            geom.material = ""
    # a camera on the forearm, palmar side, looking along the hand at the fingers
    from .scene import look_at_quat

    eye, target = np.array([0.0, -0.13, 0.20]), np.array([0.0, -0.03, 0.40])
    spec.body("robot0:forearm").add_camera(name="robot0:arm", pos=list(eye), fovy=60.0,
                                           quat=list(look_at_quat(eye, target, up=(0.0, 1.0, 0.0))))
    for body in FINGERTIP_BODIES:  # the benchmark's tip point: body origin + 2 cm along local z
        spec.body("robot0:" + body).add_site(name=f"robot0:tip_{body}", pos=[0, 0, 0.02], size=[0.003] * 3, group=5)
    if with_pads:
        add_pads(spec)
    return spec


def add_pads(spec: mujoco.MjSpec, prefix: str = "robot0:") -> None:
    """Add the 20 pad geoms, their touch sites and touch sensors (in glove order)."""
    for pad in PADS:
        body = spec.body(prefix + pad.body)
        if body is None:
            raise KeyError(f"hand body {prefix + pad.body!r} not found for pad {pad.name}")
        quat = _euler_to_quat(pad.euler)
        if pad.type == "capsule":
            gtype = mujoco.mjtGeom.mjGEOM_CAPSULE
            size = [pad.size[0], pad.size[1], 0]
            site_size = [pad.size[0] + SITE_MARGIN, pad.size[0] + SITE_MARGIN, pad.size[1] + pad.size[0] + SITE_MARGIN]
        else:
            gtype = mujoco.mjtGeom.mjGEOM_BOX
            size = list(pad.size)
            site_size = [s + SITE_MARGIN for s in pad.size]
        body.add_geom(
            name=f"{prefix}pad_{pad.name}", type=gtype, size=size, pos=list(pad.pos), quat=quat,
            rgba=PAD_RGBA, contype=1, conaffinity=0, condim=4, friction=[1.0, 0.02, 0.001],
            group=1, mass=0.0, density=0.0,
        )
        body.add_site(
            name=f"{prefix}touch_{pad.name}", type=mujoco.mjtGeom.mjGEOM_BOX, size=site_size,
            pos=list(pad.pos), quat=quat, rgba=[1, 1, 1, 0], group=5,
        )
        spec.add_sensor(
            name=f"{prefix}touch_{pad.name}", type=mujoco.mjtSensor.mjSENS_TOUCH,
            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{prefix}touch_{pad.name}",
        )


def attach_hand(
    scene: mujoco.MjSpec, prefix: str, pos, quat, mocap: bool = True, with_pads: bool = True,
    gravity_compensation: bool = True,
) -> mujoco.MjsBody:
    """Attach one hand to `scene` under a mount body at (pos, quat).

    Element names become ``{prefix}robot0:...``. With `mocap` the mount is a mocap body so
    that each simulation of a batch can move its hand root (reset noise). With
    `gravity_compensation` the hand's links do not feel gravity, as the benchmark's hand
    asset (``disable_gravity=True``).
    """
    base = scene.worldbody.add_body(name=f"{prefix}mount", pos=list(pos), quat=list(quat), mocap=mocap)
    child = hand_spec(with_pads=with_pads)
    if gravity_compensation:
        for body in child.bodies:
            body.gravcomp = 1.0
    for name in ("timestep", "iterations", "ls_iterations", "integrator", "cone"):
        setattr(child.option, name, getattr(scene.option, name))
    frame = base.add_frame()
    frame.attach_body(child.body("robot0:hand mount"), prefix, "")
    return base


def hand_names(prefix: str) -> dict[str, list[str]]:
    """Element names of one attached hand, by kind, in the project's orders."""
    p = prefix + "robot0:"
    return {
        "joints": [p + j for j in JOINT_NAMES],
        "actuators": [p + a for a in ACTUATOR_NAMES],
        "touch_sensors": [p + "touch_" + n for n in PAD_NAMES],
        "pad_geoms": [p + "pad_" + n for n in PAD_NAMES],
        "fingertips": [p + b for b in FINGERTIP_BODIES],
        "tip_sites": [p + "tip_" + b for b in FINGERTIP_BODIES],
        "palm": p + "palm",
    }
