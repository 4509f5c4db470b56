"""Table Reorientation: turn a free object on the table by 180 degrees about the vertical axis
with a palm-down Shadow Hand.

Scene. A fixed table (top at z = 0.6, friction 0.8), the object free on it at the origin, and
the hand hanging palm-down above it (fingers along +x, thumb toward +y), its palm 2 cm above the
object's top and its index/middle knuckles 1.5 cm behind the object's centre, so the object
sits under the knuckles where the fingers can curl around it. The hand height depends on the
object, so `reset` moves each simulation's mocap mount to its object's height.

Reward (facts 2.4), per step, each term logged on its own:
    distance    -10 * d_xy                          (object xy to goal xy)
    rotation     1 / (|rot| + 0.1)                  rot = 2 asin(min(1, |(q_obj * q_goal^-1)_xyz|))
    action      -0.0002 * sum(a^2)
    spin         clamp(omega_z, -10, 10)            world-frame angular velocity about +z
    tip_height   0.25 * exp(-10 * sum_tips |z_obj - z_tip|)
    success      250 on the success step
Goal: the start orientation turned by pi about world z (start yaw ~ U[-pi, pi]); goal position
is the start position (z is ignored). Success |rot| <= 0.1 rad ends the episode (terminated);
so do d_xy >= 0.05 (slid away) and a tilt of the object's z axis beyond 45 degrees; 600 steps
is a truncation.

Objects: the everyday-object family of `sim/objects/shapes.py`. A path to an .obj / .stl / .xml file
in `EnvConfig.objects` makes that file the object instead (`sim/user_objects.py`; its mass comes from
the loader, the hand height from its bounding box).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import attach_hand
from ..sim.objects.shapes import OBJECT_FRICTION, ShapeObject, add_object_body, shape_objects
from ..sim.quat import quat_mul, rotation_distance, tilt_cos, yaw_quat
from ..sim.user_objects import UserObject, load_user_object
from ..xp import namespace
from .base import EnvConfig, Task, VTDexEnv
from .common import (KNUCKLE_MID, FreeObjectState, distance_term, mount_pose, spin_term,
                     tip_height_term)

# -- reward terms (the ones shared with the in-hand task are in tasks/common.py) --------------------------------
def rotation_term(rot: np.ndarray, eps: float = 0.1) -> np.ndarray:
    """1 / (|rot| + eps) (numpy arrays or torch tensors, vtdexmanip.xp)."""
    return 1.0 / (namespace(rot).abs(rot) + eps)


# -- the task --------------------------------------------------------------------------------------------------
@dataclass
class TableReorientConfig:
    episode_length: int = 600
    reward_scales: dict[str, float] = field(default_factory=lambda: {
        "distance": 10.0, "rotation": 1.0, "action": 0.0002, "spin": 1.0, "tip_height": 0.25, "success": 250.0})
    """Scale of each reward term (the env multiplies and sums them in this order)."""
    solver_iterations: int = scene.FREE_OBJECT_ITERATIONS
    """Newton iterations (line search: `solver_ls_iterations`); fewer leave spurious spins (sim/scene.py)."""
    solver_ls_iterations: int = scene.FREE_OBJECT_LS_ITERATIONS
    rotation_eps: float = 0.1
    spin_clip: float = 10.0
    success_tolerance: float = 0.1
    """rad: |rot| at or below this is success."""
    goal_yaw: float = math.pi
    fall_distance: float = 0.05
    """m: d_xy at or above this ends the episode (slid away)."""
    max_tilt_deg: float = 45.0
    xy_noise: float = 0.015
    friction: float = OBJECT_FRICTION
    density: float | None = 1000.0
    """kg/m^3 of the built-in objects (the original's default density); None keeps their real-world masses,
    which are 2-5x lighter and let a flicking hand slide or tip them in most random episodes (deviations)."""
    palm_clearance: float = 0.02
    """Palm surface above the object's top at the zero pose (m)."""
    knuckle_offset: float = 0.015
    """How far the index/middle knuckles sit behind the object's centre, towards the wrist (m)."""
    hand_q_interval: float = 0.2
    hand_v_interval: float = 0.0
    drop_gap: float = 0.001
    """The object starts this far above the table."""
    ego_eye: tuple[float, float, float] = (0.3, 0.25, 0.25)
    ego_lookat: tuple[float, float, float] = (0.0, 0.0, 0.04)
    third_eye: tuple[float, float, float] = (0.1, -0.38, 0.22)
    third_lookat: tuple[float, float, float] = (0.0, 0.0, 0.04)
    """Cameras, relative to the table top's centre (0, 0, 0.6)."""


PALM_DOWN_ROT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # fingers +x, thumb +y, palm -z


class TableReorientTask(FreeObjectState, Task):
    name = "table_reorient"
    gym_id = "VTDex-TableReorient-v0"
    title = "Table Reorientation"
    progress_label = "rotation progress pi - |rot| (rad)"
    array_backends = ("numpy", "torch")
    reward_only_fields = ("reward_scales", "spin_clip", "rotation_eps")

    @classmethod
    def default_config(cls) -> TableReorientConfig:
        return TableReorientConfig()

    def objects(self, split: str) -> tuple[ShapeObject, ...]:
        objs = shape_objects(split)
        d = self.config.density
        if d is None:
            return objs
        return tuple(o.scaled(1.0, mass=float(np.clip(d * sum(p.volume() for p in o.parts), 0.01, 5.0)))
                     for o in objs)

    def user_object(self, path: str) -> UserObject:
        return load_user_object(path)

    # -- scene ------------------------------------------------------------------------------------
    def mount_pose(self, obj) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        top = scene.TABLE_HEIGHT + 2.0 * float(obj.half_extents[2])
        return mount_pose(PALM_DOWN_ROT, KNUCKLE_MID, (-cfg.knuckle_offset, 0.0, top + cfg.palm_clearance))

    def object_start(self, obj) -> np.ndarray:
        return np.array([0.0, 0.0, scene.TABLE_HEIGHT + float(obj.half_extents[2]) + self.config.drop_gap])

    def build_spec(self, obj, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep, iterations=cfg.solver_iterations,
                               ls_iterations=cfg.solver_ls_iterations)
        scene.add_table(spec, friction=cfg.friction)
        add_object_body(spec, obj, self.object_start(obj), cfg.friction)
        # the goal pose lives in a geom-less mocap body: part of the simulation state (saved, restored)
        spec.worldbody.add_body(name="goal", pos=list(self.object_start(obj)), mocap=True)
        pos, quat = self.mount_pose(obj)
        attach_hand(spec, "rh/", pos, quat)
        top = scene.TABLE_HEIGHT
        # facts: eye (0.3, 0.3, 0.4), lookat (0, 0, 0.05) above the table top. Our fingers point along +x
        # (the original's along -y), so the same offset looks at the hand from the fingertip / thumb side;
        # it is lowered a little so that the object under the fingers stays visible.
        scene.add_camera(spec, "ego", np.array(cfg.ego_eye) + [0, 0, top], np.array(cfg.ego_lookat) + [0, 0, top])
        scene.add_camera(spec, "third", np.array(cfg.third_eye) + [0, 0, top], np.array(cfg.third_lookat) + [0, 0, top])
        return spec

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("object_joint")
        self.obj_q = int(m.jnt_qposadr[joint.id])
        self.obj_d = int(m.jnt_dofadr[joint.id])
        self.goal_mocap = int(m.body_mocapid[m.body("goal").id])
        self._sim = env.sim
        n = env.num_envs
        self.start_pos = np.array([self.object_start(env.objects[k]) for k in env.object_index])
        self.mount_pos = np.array([self.mount_pose(env.objects[k])[0] for k in env.object_index])
        self.start_quat = env.reset_constant(np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)))
        """(N, 4) each env's start orientation (written by `reset`: host, or float64 on the device in "torch" mode)."""
        # where the reset code reads them: these arrays ("numpy") or float64 device copies ("torch")
        self._start_pos_r, self._mount_pos_r = env.reset_constant(self.start_pos), env.reset_constant(self.mount_pos)

    @property
    def goal_pos(self) -> np.ndarray:
        """(N, 3) goal position: a view of the "goal" mocap body, so it is saved with the simulation state."""
        return self._sim.mocap_pos[:, self.goal_mocap]

    @property
    def goal_quat(self) -> np.ndarray:
        """(N, 4) goal orientation (w, x, y, z): a view of the "goal" mocap body's quaternion."""
        return self._sim.mocap_quat[:, self.goal_mocap]

    # -- state access -------------------------------------------------------------------------------
    def rotation_error(self, env: VTDexEnv) -> np.ndarray:
        q, goal = self.object_quat(env), self.goal_quat
        xp = namespace(q)
        if xp is not np:
            # near |rot| = pi (the start: the goal is half a turn away) the asin's argument is near 1, where it
            # amplifies float32 round-off ~100x: the (N, 4) quaternions go through it in float64, as on numpy
            return xp.astype(rotation_distance(xp.astype(q, xp.float64), xp.astype(goal, xp.float64)), q.dtype)
        return rotation_distance(q, goal)

    # -- reset --------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        n = len(ids)  # numpy ids, or with array_backend "torch" a device index tensor (vtdexmanip.xp)
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval)
        env.sim.mocap_pos[ids, int(env.mocap_ids["rh/"])] = env.to_state(self._mount_pos_r[ids])
        noise = env.cfg.reset_noise
        xy = cfg.xy_noise * env.uniform(-1.0, 1.0, (n, 2)) if noise else env.reset_zeros((n, 2))
        yaw = env.uniform(-math.pi, math.pi, (n,)) if noise else env.reset_zeros((n,))
        pos = self._start_pos_r[ids]  # a copy (index array)
        pos[:, :2] += xy
        quat = yaw_quat(yaw)
        env.sim.qpos[ids, self.obj_q:self.obj_q + 3] = env.to_state(pos)
        env.sim.qpos[ids, self.obj_q + 3:self.obj_q + 7] = env.to_state(quat)
        env.sim.qvel[ids, self.obj_d:self.obj_d + 6] = 0.0
        self.start_quat[ids] = quat
        env.sim.mocap_pos[ids, self.goal_mocap] = env.to_state(pos)
        goal_yaw = yaw_quat(env.reset_zeros((n,)) + cfg.goal_yaw)
        env.sim.mocap_quat[ids, self.goal_mocap] = env.to_state(quat_mul(goal_yaw, quat))

    # -- reward, success, termination -----------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        return {
            "distance": distance_term(self.xy_distance(env)),
            "rotation": rotation_term(self.rotation_error(env), cfg.rotation_eps),
            "spin": spin_term(self.object_angvel(env)[:, 2], cfg.spin_clip),
            "tip_height": tip_height_term(env.tip_positions()[:, :, 2], self.object_pos(env)[:, 2]),
        }

    def success(self, env: VTDexEnv) -> np.ndarray:
        return self.rotation_error(env) <= self.config.success_tolerance

    def slid_away(self, env: VTDexEnv) -> np.ndarray:
        return self.xy_distance(env) >= self.config.fall_distance

    def tilted(self, env: VTDexEnv) -> np.ndarray:
        return tilt_cos(self.object_quat(env)) <= math.cos(math.radians(self.config.max_tilt_deg))

    def terminated(self, env: VTDexEnv) -> np.ndarray:
        return env.success_buf | self.success(env) | self.slid_away(env) | self.tilted(env)

    def progress(self, env: VTDexEnv) -> np.ndarray:
        return math.pi - self.rotation_error(env)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """Object pos - goal pos (3), object quat (4), linear velocity (3), 0.2 x angular velocity (3),
        goal quat (4), rotation error (1): 18 values (numpy float64, or tensors in the state's dtype)."""
        pos = self.object_pos(env)
        return namespace(pos).concat([
            pos - self.goal_pos, self.object_quat(env), self.object_linvel(env),
            0.2 * self.object_angvel(env), self.goal_quat, self.rotation_error(env)[:, None],
        ], axis=1)


__all__ = ["TableReorientConfig", "TableReorientTask", "rotation_term"]
