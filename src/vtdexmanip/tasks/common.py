"""Pieces several tasks share: per-object hand mounts, free-object state, hand-frame facts and the
reward terms that more than one task uses. Tasks import this module and `base`, never each other."""

from __future__ import annotations

import mujoco
import numpy as np

from ..sim.quat import quat_rotate
from ..xp import float_array, namespace
from .base import VTDexEnv, action_term  # noqa: F401  (action_term: the env applies it; kept here by name)

# Palm-frame facts from the hand model (mount frame, metres): the palm's collision box spans
# x in [-0.043, 0.043], z in [0.279, 0.377]; its palmar face is at y = -0.0011 (the pads stand
# 3 mm proud of it). The knuckle line (index/middle) is at z = 0.387.
PALM_FACE_Y = -0.0011
PALM_CENTER = np.array([0.0, PALM_FACE_Y, 0.33])
KNUCKLE_MID = np.array([0.022, PALM_FACE_Y, 0.387])


def mount_pose(rot: np.ndarray, local_point: np.ndarray, world_point) -> tuple[np.ndarray, np.ndarray]:
    """Mount pose that puts the hand-frame point `local_point` at `world_point` with orientation `rot`."""
    pos = np.asarray(world_point, dtype=float) - rot @ local_point
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.flatten())
    return pos, quat


def mount_homes(env: VTDexEnv) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-env home pose (pos (N, 3), quat (N, 4)) of each hand's mocap mount, read from each env's own model.

    The hand's height follows the object, so the mounts differ between objects; `VTDexEnv` resets
    every mount to the first model's pose, and `place_hands` puts each env's hand back over its object.
    Host arrays, or with array_backend "torch" float64 tensors on the device (`VTDexEnv.reset_constant`).
    """
    out = {}
    for prefix in env.mocap_ids:
        pos = np.array([m.body(prefix + "mount").pos for m in env.object_models])
        quat = np.array([m.body(prefix + "mount").quat for m in env.object_models])
        out[prefix] = (env.reset_constant(pos[env.object_index]), env.reset_constant(quat[env.object_index]))
    return out


def place_hands(env: VTDexEnv, ids: np.ndarray, homes: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Each env's hand mounts at `homes` (`mount_homes`); numpy ids or a device index tensor."""
    for prefix in env.mocap_ids:
        pos, quat = homes[prefix]
        env.place_mount(ids, prefix, pos[ids], quat[ids])


# -- the hand finds the object: one mount per task, objects at their own offsets ----------------------------
PLACEMENTS = ("task", "object")
"""How BottleCap, Faucet and Lever place hand and object (`placement` in their configs):

* ``"task"`` (the benchmark protocol): the hand's mount is the task's, one pose for every object, and each
  named object stands at its own offset (`part_offsets`) from the task's reference point, so the offset from
  the hand to the part it must touch differs across objects (and across resets, by the hand's root noise);
* ``"object"``: the mount is computed from each object's geometry (a fixed clearance above its part and a
  fixed offset from its axis): the hand starts at the same place relative to every part. Runs recorded
  before protocol 2 use it (`rl.run_config.PROTOCOL`); it is kept for them and for the placement ablation."""


def check_placement(value: str) -> str:
    if value not in PLACEMENTS:
        raise ValueError(f"placement must be one of {', '.join(PLACEMENTS)}, got {value!r} "
                         "(--task-set placement=task or placement=object)")
    return value


def part_offsets(seen: list[str], unseen: list[str], half_span: float, unseen_beyond: float,
                 seed: int) -> dict[str, float]:
    """Offsets (m) of the named objects along one axis: the seen objects get evenly spaced values over
    [-half_span, half_span] in a fixed shuffled order (`seed`), the unseen ones values outside that range,
    alternately below and above it, up to `unseen_beyond` beyond its ends, so that they sit where no seen
    object does. Deterministic: the same names give the same offsets."""
    rng = np.random.default_rng(seed)
    out = {}
    grid = np.linspace(-half_span, half_span, len(seen)) if len(seen) > 1 else np.zeros(len(seen))
    for name, value in zip(seen, grid[rng.permutation(len(seen))]):
        out[name] = float(value)
    pairs = (len(unseen) + 1) // 2
    values = []
    for j in range(len(unseen)):
        step = (j // 2 + 1) / pairs
        values.append((1 if j % 2 else -1) * (half_span + unseen_beyond * step))
    values = np.array(values)[rng.permutation(len(unseen))] if unseen else []
    for name, value in zip(unseen, values):
        out[name] = float(value)
    return out


def shift_new_bodies(spec: mujoco.MjSpec, before: set[str], shift, stand_body: str | None = None,
                     stand_radius: float = 0.02) -> None:
    """Move the top-level bodies added to `spec` since `before` (their names) by `shift` (x, y, z; m). With a
    `stand_body` (a static body among them whose origin stands on the table) a raised object gets a stand:
    a cylinder of `stand_radius` from the table to the body's origin, visual only; it is an invisible slot
    when the object is not raised, so that every object of a task keeps one model layout."""
    shift = np.asarray(shift, dtype=float)
    for body in spec.worldbody.bodies:
        if body.name not in before:
            body.pos = (np.asarray(body.pos, dtype=float) + shift).tolist()
    if stand_body is None:
        return
    body = spec.body(stand_body)
    # visual only (no contacts, no mass), so that raised and unraised objects keep one collision structure
    geom = body.add_geom(name="object_stand", type=mujoco.mjtGeom.mjGEOM_CYLINDER, rgba=[0.45, 0.45, 0.45, 1],
                         contype=0, conaffinity=0, mass=0.0, density=0.0, size=[stand_radius, 0.0005, 0])
    if shift[2] > 1e-4:
        geom.size = [stand_radius, shift[2] / 2, 0]
        geom.pos = [0, 0, -shift[2] / 2]
    else:  # transparent, in the same geom group (a group of its own would split the Warp back end's batches)
        geom.rgba = [0, 0, 0, 0]


def top_level_bodies(spec: mujoco.MjSpec) -> set[str]:
    return {b.name for b in spec.worldbody.bodies}


def world_angular_velocity(q: np.ndarray, qvel_rot: np.ndarray) -> np.ndarray:
    """A free joint's angular velocity is in the body frame; this rotates it into the world frame."""
    return quat_rotate(q, qvel_rot)


class FreeObjectState:
    """State accessors of a task whose object sits on a free joint (``obj_q`` / ``obj_d`` addresses, ``goal_pos``);
    numpy arrays or, with array_backend "torch", tensors on the sim's device (vtdexmanip.xp)."""

    def object_pos(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.obj_q:self.obj_q + 3]

    def object_quat(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.obj_q + 3:self.obj_q + 7]

    def object_linvel(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qvel[:, self.obj_d:self.obj_d + 3]

    def object_angvel(self, env: VTDexEnv) -> np.ndarray:
        """World-frame angular velocity (N, 3)."""
        return world_angular_velocity(self.object_quat(env), env.sim.qvel[:, self.obj_d + 3:self.obj_d + 6])

    def xy_distance(self, env: VTDexEnv) -> np.ndarray:
        d = self.object_pos(env)[:, :2] - self.goal_pos[:, :2]
        return namespace(d).linalg.vector_norm(d, axis=1)  # numpy: np.linalg.norm(d, axis=1) itself


# -- reward terms used by more than one task --------------------------------------------------------------
# Each takes numpy arrays or torch tensors and returns the same kind (vtdexmanip.xp).
def angle_term(theta: np.ndarray, cap: float = 7.0) -> np.ndarray:
    """Joint angle capped at `cap` (BottleCap's cap, Faucet's handle)."""
    return namespace(theta).clip(theta, max=cap)


def tip_height_term(tip_z: np.ndarray, target_z: np.ndarray) -> np.ndarray:
    """exp(-10 * sum over the five tips of |target_z - tip_z|); tip_z (N, 5), target_z (N,)."""
    xp = namespace(tip_z, target_z)
    return xp.exp(-10.0 * xp.sum(xp.abs(xp.asarray(target_z)[:, None] - tip_z), axis=1))


def distance_term(d_xy: np.ndarray) -> np.ndarray:
    return -float_array(d_xy, namespace(d_xy))


def spin_term(omega_z: np.ndarray, clip: float = 10.0) -> np.ndarray:
    return namespace(omega_z).clip(omega_z, -clip, clip)
