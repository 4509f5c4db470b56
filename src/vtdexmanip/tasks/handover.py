"""Bimanual Hand-over: one palm-up Shadow Hand throws an object, the other catches it.

Two palm-up hands 1 m apart on the y axis (giver at y = 0, receiver at y = -1), fingers toward each
other, no table. The object starts over the giver's palm; the goal (a mocap body ``goal`` in geom group 5,
unseen by the cameras) is over the receiver's palm with a random orientation. Actions: 40 (giver's 20,
then receiver's 20). Observations: both hands' proprioception, the receiver's 20 pads, and the original's
338-value privileged actor state (`privileged`). Reward ``goal`` = exp(-0.2 (50 |p_goal - p_obj| +
rot_dist)); success: within 3 cm of the goal (latched); termination: the object falls below the palms;
75 steps. Objects: `sim/objects/handover.py`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import FINGERTIP_BODIES, attach_hand, hand_names
from ..sim.objects.handover import (NUM_SLOTS, SEEN_OBJECTS, UNSEEN_OBJECTS, HandoverObject, handover_objects,
                                    part_geom_kwargs)
from ..sim.quat import quat_conj, quat_mul, rotation_distance
from ..xp import float_array, namespace
from .base import EnvConfig, Task, VTDexEnv

GIVER, RECEIVER = "giver/", "receiver/"
HANDS = (GIVER, RECEIVER)
UNUSED_CONAFFINITY = 2
"""Collision bit of the objects' unused geom slots: no geom of the scene has it in its contype."""
GOAL_GROUP = 5
"""Geom group of the goal marker: not rendered by the scene cameras (groups 0-2)."""

# Palm-up hand frame facts (hand-mount frame of `sim/hand.py`: fingers +z, palm normal -y, thumb +x).
PALM_CONTACT_Y = -0.004
"""Local y of the palm's contact surface: the top of the palm pad (the palm box is at -0.0011)."""
PALM_POINT_Z = 0.345
"""Local z of the object's start point: between the palm's centre (0.33) and the knuckles (0.385)."""

PRIV_PER_HAND = 24 + 24 + 24 + 5 * 13 + 20
PRIV_OBJECT = 7 + 3 + 3 + 7 + 4
PRIVILEGED_DIM = 2 * PRIV_PER_HAND + PRIV_OBJECT  # 338


@dataclass(frozen=True)
class UserHandoverObject:
    """A user mesh / MJCF object (`sim.user_objects.UserObject`) in this task's object interface.

    `ipos` / `iquat` are the object's inertial frame in the file's (bounding-box-centred) frame: the
    object body is aligned to it like the built-in objects, and the goal marker is shifted back by it.
    """

    name: str
    user: object
    ipos: tuple[float, float, float]
    iquat: tuple[float, float, float, float]
    friction: float = 1.0

    @property
    def mass(self) -> float:
        return float(self.user.mass)

    @property
    def half_extents(self) -> np.ndarray:
        return np.asarray(self.user.half_extents, dtype=float)

    @property
    def bounding_radius(self) -> float:
        return float(np.linalg.norm(self.half_extents) + np.linalg.norm(self.ipos))

    @property
    def rest_height(self) -> float:
        ext = self.half_extents
        return float(0.5 * (ext.min() + ext.max()))


# -- quaternions (w, x, y, z) ------------------------------------------------------------------------------


def quat_about(axis, angle: np.ndarray) -> np.ndarray:
    """Quaternions of rotations by `angle` (array: numpy, float64, or a floating tensor, whose dtype and
    device the result keeps) about a fixed unit `axis` (Python data)."""
    xp = namespace(angle)
    half = 0.5 * float_array(angle, xp)
    axis = np.asarray(axis, dtype=float) if xp is np else xp.asarray(axis, dtype=half.dtype, device=half.device)
    return xp.concat([xp.cos(half)[..., None], xp.sin(half)[..., None] * axis], axis=-1)


def random_xy_quat(env: VTDexEnv, n: int) -> np.ndarray:
    """rot_x(U[-pi, pi]) * rot_y(U[-pi, pi]), the original's `randomize_rotation` (draws from `env.uniform`:
    the env's numpy Generator, or its device generator with array_backend "torch")."""
    ax, ay = env.uniform(-math.pi, math.pi, (2, n))
    return quat_mul(quat_about((1.0, 0.0, 0.0), ax), quat_about((0.0, 1.0, 0.0), ay))


# -- reward terms ----------------------------------------------------------------------------------------
def goal_distance(p_obj: np.ndarray, p_goal: np.ndarray) -> np.ndarray:
    """|p_goal - p_obj| over the last axis (numpy arrays or torch tensors, vtdexmanip.xp)."""
    xp = namespace(p_obj, p_goal)
    return xp.linalg.vector_norm(xp.asarray(p_goal) - xp.asarray(p_obj), axis=-1)


def goal_reward(dist: np.ndarray, rot_dist: np.ndarray, dist_scale: float = 50.0, rot_scale: float = 1.0,
                temperature: float = 0.2) -> np.ndarray:
    """exp(-temperature * (dist_scale * dist + rot_scale * rot_dist)); 1 exactly at the goal pose."""
    xp = namespace(dist, rot_dist)
    return xp.exp(-temperature * (dist_scale * xp.asarray(dist) + rot_scale * xp.asarray(rot_dist)))


# -- scene helpers -----------------------------------------------------------------------------------------
def palm_up_rotation(yaw: float) -> np.ndarray:
    """Rotation (hand frame -> world) of a palm-up hand: palm normal +z, fingers along rot_z(yaw) @ -y."""
    base = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])  # columns: images of x, y, z
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ base


def mat_to_quat(mat: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(mat, dtype=float).flatten())
    return q


@dataclass
class HandoverConfig:
    episode_length: int = 75
    reward_scales: dict[str, float] = field(default_factory=lambda: {"goal": 1.0, "success": 0.0})
    """Scale of each reward term (the env multiplies and sums them in this order). The original's +250
    success bonus never fires (its condition is dist <= 0): 0 by default."""
    dist_scale: float = 50.0
    rot_scale: float = 1.0
    temperature: float = 0.2
    success_tolerance: float = 0.03
    fall_margin: float = 0.29
    """Termination when the object is this far below the palm surface (the original: 0.49 - 0.2)."""
    mount_height: float = 0.49
    hand_distance: float = 1.0
    start_clearance: float = 0.01
    """Gap between the object's bounding sphere and the giver's palm at the start (m)."""
    start_along: float = 0.39
    goal_along: float = 0.36
    """Start / goal points, metres from the giver's / receiver's mount along its fingers: the original's
    start (0, -0.39) and goal (0, -0.64) with mounts 1 m apart, a 0.25 m throw (was 0.345 / 0.345: 0.31 m)."""
    position_noise: float = 0.01
    hand_q_interval: float = 0.2
    hand_v_interval: float = 0.0
    hand_gravity_compensation: bool = True
    object_condim: int = 4
    camera_lookat: tuple[float, float, float] = (0.0, -0.5, 0.05)
    """Camera target relative to (0, 0, palm surface): midway between the palms, 5 cm up."""
    camera_offset: tuple[float, float, float] = (0.55, 0.0, 0.45)
    third_offset: tuple[float, float, float] = (-0.35, -0.3, 0.5)
    fovy: float = 45.0


class HandoverTask(Task):
    sim_outputs = ("site_xpos", "xpos", "xquat", "qfrc_actuator")
    name = "handover"
    gym_id = "VTDex-Handover-v0"
    title = "Bimanual Hand-over"
    hand_prefixes = HANDS
    tactile_hand = RECEIVER
    actor_privileged = True
    progress_label = "fraction of the start-goal distance covered"
    array_backends = ("numpy", "torch")
    reward_only_fields = ("reward_scales", "dist_scale", "rot_scale", "temperature")

    @classmethod
    def default_config(cls) -> HandoverConfig:
        return HandoverConfig()

    def objects(self, split: str) -> tuple[HandoverObject, ...]:
        return handover_objects(split)

    # -- geometry -------------------------------------------------------------------------------------
    @property
    def palm_surface_z(self) -> float:
        return self.config.mount_height - PALM_CONTACT_Y

    def mount_pose(self, prefix: str) -> tuple[np.ndarray, np.ndarray]:
        cfg = self.config
        if prefix == GIVER:
            return np.array([0.0, 0.0, cfg.mount_height]), mat_to_quat(palm_up_rotation(0.0))
        return np.array([0.0, -cfg.hand_distance, cfg.mount_height]), mat_to_quat(palm_up_rotation(math.pi))

    def palm_point(self, prefix: str, along: float = PALM_POINT_Z) -> np.ndarray:
        """World point on the palm's contact surface `along` metres from the mount along the fingers."""
        pos, quat = self.mount_pose(prefix)
        mat = np.zeros(9)
        mujoco.mju_quat2Mat(mat, quat)
        return pos + mat.reshape(3, 3) @ np.array([0.0, PALM_CONTACT_Y, along])

    def start_position(self, obj: HandoverObject) -> np.ndarray:
        return self.palm_point(GIVER, self.config.start_along) + [0.0, 0.0, obj.bounding_radius +
                                                                  self.config.start_clearance]

    def goal_position(self, obj: HandoverObject) -> np.ndarray:
        return self.palm_point(RECEIVER, self.config.goal_along) + [0.0, 0.0, obj.rest_height]

    # -- scene ----------------------------------------------------------------------------------------
    def build_spec(self, obj: HandoverObject | UserHandoverObject, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep)
        spec.compiler.alignfree = True  # objects are already in their principal frame; this keeps it exact
        spec.stat.center = [0.0, -0.5 * cfg.hand_distance, self.palm_surface_z]
        for prefix in HANDS:
            pos, quat = self.mount_pose(prefix)
            attach_hand(spec, prefix, pos, quat)
        if cfg.hand_gravity_compensation:
            for body in spec.bodies:
                if body.name.startswith(HANDS) and not body.name.endswith("mount"):
                    body.gravcomp = 1.0

        body = spec.worldbody.add_body(name="object", pos=list(self.start_position(obj)))
        body.add_freejoint(name="object_joint")
        goal = spec.worldbody.add_body(name="goal", pos=list(self.goal_position(obj)), mocap=True)
        if isinstance(obj, UserHandoverObject):
            self._add_user_geoms(obj, body, goal)
        else:
            self._add_part_geoms(obj, body, goal)

        # velocities of the fingertip bodies and of the object (world frame, body-frame origin)
        xbody = mujoco.mjtObj.mjOBJ_XBODY
        for prefix in HANDS:
            for tip in FINGERTIP_BODIES:
                for kind, stype in (("linvel", mujoco.mjtSensor.mjSENS_FRAMELINVEL),
                                    ("angvel", mujoco.mjtSensor.mjSENS_FRAMEANGVEL)):
                    spec.add_sensor(name=f"{prefix}{tip}_{kind}", type=stype, objtype=xbody,
                                    objname=f"{prefix}robot0:{tip}")
        spec.add_sensor(name="object_linvel", type=mujoco.mjtSensor.mjSENS_FRAMELINVEL, objtype=xbody,
                        objname="object")
        spec.add_sensor(name="object_angvel", type=mujoco.mjtSensor.mjSENS_FRAMEANGVEL, objtype=xbody,
                        objname="object")

        lookat = np.array(cfg.camera_lookat) + [0.0, 0.0, self.palm_surface_z]
        scene.add_camera(spec, "ego", lookat + cfg.camera_offset, lookat, fovy=cfg.fovy)
        scene.add_camera(spec, "third", lookat + cfg.third_offset, lookat, fovy=cfg.fovy)
        return spec

    def _add_part_geoms(self, obj: HandoverObject, body: mujoco.MjsBody, goal: mujoco.MjsBody) -> None:
        cfg = self.config
        total = sum(p.volume for p in obj.parts)
        for k in range(NUM_SLOTS):
            if k < len(obj.parts):
                p = obj.parts[k]
                kw = part_geom_kwargs(p)
                body.add_geom(name=f"object_{k}", rgba=list(p.rgba), mass=obj.mass * p.volume / total,
                              contype=1, conaffinity=1, condim=cfg.object_condim,
                              friction=[obj.friction, 0.01, 0.0001], **kw)
                goal.add_geom(name=f"goal_{k}", rgba=[p.rgba[0], p.rgba[1], p.rgba[2], 0.4], group=GOAL_GROUP,
                              contype=0, conaffinity=0, mass=0.0, density=0.0, **kw)
            else:  # an unused slot keeps the model layout of every object the same
                # MuJoCo leaves geoms with contype = conaffinity = 0 out of the collision BVH, whose size is
                # part of MjData's layout; the object's unused slots therefore keep conaffinity bit 2, which no
                # geom of the scene has in its contype: they collide with nothing.
                scene.add_hidden_sphere(body, f"object_{k}", contype=0, conaffinity=UNUSED_CONAFFINITY)
                scene.add_hidden_sphere(goal, f"goal_{k}", contype=0, conaffinity=0, group=GOAL_GROUP)

    def _add_user_geoms(self, obj: UserHandoverObject, body: mujoco.MjsBody, goal: mujoco.MjsBody) -> None:
        from ..sim.meshes import DEFAULT_RGBA

        obj.user.add_geoms(body, "object_", contype=1, conaffinity=1, condim=self.config.object_condim,
                           friction=[obj.friction, 0.01, 0.0001])
        # the object body is aligned to the inertial frame: put the marker's geometry back where it is in that frame
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, np.asarray(obj.iquat, dtype=float))
        shape = goal.add_body(name="goal_shape", pos=list(-rot.reshape(3, 3).T @ np.asarray(obj.ipos)),
                              quat=list(quat_conj(obj.iquat)))
        rgba = list(obj.user.rgba or DEFAULT_RGBA)[:3] + [0.4]
        obj.user.add_geoms(shape, "goal_", contype=0, conaffinity=0, group=GOAL_GROUP, rgba=rgba,
                           mass=0.0, density=0.0)

    def user_object(self, path: str) -> UserHandoverObject:
        """A hand-over object from a mesh (.obj / .stl) or MJCF fragment (.xml), in metres, via `sim/user_objects.py`.

        Its layout differs from the built-in objects' (other geoms, mesh assets): run it in an env of its own.
        """
        from ..sim.user_objects import load_user_object

        user = load_user_object(path)
        probe = mujoco.MjSpec()
        body = probe.worldbody.add_body(name="object")
        body.add_freejoint()
        user.add_geoms(body, "object_")
        m = probe.compile()
        b = m.body("object").id
        obj = UserHandoverObject(name=user.name, user=user, ipos=tuple(float(v) for v in m.body_ipos[b]),
                                 iquat=tuple(float(v) for v in m.body_iquat[b]))
        if obj.half_extents.max() > 0.1:
            raise ValueError(f"user object {path}: {2 * obj.half_extents.max():.3f} m is too large to hold in one "
                             "hand; the hand-over task takes objects up to 0.2 m (scale the file)")
        return obj

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("object_joint")
        self.obj_q, self.obj_d = int(joint.qposadr[0]), int(joint.dofadr[0])
        self.goal_mocap = int(m.body_mocapid[m.body("goal").id])
        self.obj_body = m.body("object").id
        self.tip_bodies = np.array([[m.body(n).id for n in hand_names(p)["fingertips"]] for p in HANDS])
        self.tip_vel_adr = np.array([[[m.sensor_adr[m.sensor(f"{p}{t}_{k}").id] for k in ("linvel", "angvel")]
                                      for t in FINGERTIP_BODIES] for p in HANDS])  # (hand, tip, lin/ang)
        self.obj_vel_adr = (m.sensor_adr[m.sensor("object_linvel").id], m.sensor_adr[m.sensor("object_angvel").id])
        self.touch_adr = {p: np.array([m.sensor_adr[m.sensor(s).id] for s in hand_names(p)["touch_sensors"]])
                          for p in HANDS}
        self.qfrc_actuator = env.sim["qfrc_actuator"]
        self.start_pos = np.array([self.start_position(o) for o in env.objects])[env.object_index]
        self.goal_pos = np.array([self.goal_position(o) for o in env.objects])[env.object_index]
        """(N, 3) host array: the reset code's goal positions."""
        self.nominal_distance = goal_distance(self.start_pos, self.goal_pos)
        # where the reset code reads them: these arrays ("numpy") or float64 device copies ("torch")
        self._start_pos_r, self._goal_pos_r = env.reset_constant(self.start_pos), env.reset_constant(self.goal_pos)
        # where the per-step code indexes and compares: these arrays ("numpy") or device copies ("torch")
        self._goal_pos_d, self._nominal_distance_d = env.on_device(self.goal_pos), env.on_device(self.nominal_distance)
        self._tip_bodies_d = [env.on_device(self.tip_bodies[h]) for h in range(len(HANDS))]
        self._tip_vel_idx_d = [[env.on_device(self.tip_vel_adr[h, :, k, None] + np.arange(3)) for k in (0, 1)]
                               for h in range(len(HANDS))]  # (5, 3) sensordata columns of each tip's lin / ang vel
        self._obj_vel_idx_d = [env.on_device(adr + np.arange(3)) for adr in self.obj_vel_adr]
        self._touch_adr_d = {p: env.on_device(adr) for p, adr in self.touch_adr.items()}
        self.fall_z = self.palm_surface_z - self.config.fall_margin
        n = len(HANDS)
        self.hand_slices = [slice(i * len(env.hand_qadr) // n, (i + 1) * len(env.hand_qadr) // n) for i in range(n)]
        self.action_slices = [slice(i * env.num_actions // n, (i + 1) * env.num_actions // n) for i in range(n)]

    # -- state access ------------------------------------------------------------------------------------
    def object_pos(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.obj_q:self.obj_q + 3]

    def object_quat(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.obj_q + 3:self.obj_q + 7]

    def goal_quat(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.mocap_quat[:, self.goal_mocap]

    def goal_dist(self, env: VTDexEnv) -> np.ndarray:
        return goal_distance(self.object_pos(env), self._goal_pos_d)

    def hand_touch(self, env: VTDexEnv, prefix: str) -> np.ndarray:
        """(N, 20) touch forces of either hand's pads (the tactile group holds only the receiver's)."""
        return env.sim["sensordata"][:, self._touch_adr_d[prefix]]

    # -- reset ----------------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval, signed=True)
        n = len(ids)  # numpy ids, or with array_backend "torch" a device index tensor (vtdexmanip.xp)
        pos = self._start_pos_r[ids]  # a copy (index array)
        quat = env.reset_zeros((n, 4))
        quat[:, 0] = 1.0
        if env.cfg.reset_noise:
            pos += cfg.position_noise * env.uniform(-1.0, 1.0, (n, 3))
            quat = random_xy_quat(env, n)
        env.sim.qpos[ids, self.obj_q:self.obj_q + 3] = env.to_state(pos)
        env.sim.qpos[ids, self.obj_q + 3:self.obj_q + 7] = env.to_state(quat)
        env.sim.qvel[ids, self.obj_d:self.obj_d + 6] = 0.0
        env.sim.mocap_pos[ids, self.goal_mocap] = env.to_state(self._goal_pos_r[ids])
        env.sim.mocap_quat[ids, self.goal_mocap] = env.to_state(random_xy_quat(env, n))

    # -- reward, success, termination -------------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        rot = rotation_distance(self.object_quat(env), self.goal_quat(env))
        return {
            "goal": goal_reward(self.goal_dist(env), rot, cfg.dist_scale, cfg.rot_scale, cfg.temperature),
        }

    def success(self, env: VTDexEnv) -> np.ndarray:
        return self.goal_dist(env) < self.config.success_tolerance

    def terminated(self, env: VTDexEnv) -> np.ndarray:
        return self.object_pos(env)[:, 2] < self.fall_z

    def progress(self, env: VTDexEnv) -> np.ndarray:
        d = self.goal_dist(env)
        return namespace(d).clip(1.0 - d / self._nominal_distance_d, 0.0, 1.0)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """The original's 338-value actor state, clipped to [-5, 5] (numpy float64, or tensors in the state's
        dtype): per hand joint positions (scaled), velocities, 10 x actuator forces, the five fingertips' pose
        and velocities, last actions; then the object's pose and velocities, the goal and their rotation."""
        sim, data = env.sim, env.sim["sensordata"]
        lo, hi = env._hand_lo_d, env._hand_hi_d
        q, qd = sim.qpos[:, env._hand_qadr_d], sim.qvel[:, env._hand_dadr_d]
        xp = namespace(q)
        unscaled = (2.0 * q - hi - lo) / (hi - lo)
        force = 10.0 * self.qfrc_actuator[:, env._hand_dadr_d]
        parts = []
        for h in range(len(HANDS)):
            js = self.hand_slices[h]
            bodies, (lin_idx, ang_idx) = self._tip_bodies_d[h], self._tip_vel_idx_d[h]
            tips = xp.concat([sim["xpos"][:, bodies], sim["xquat"][:, bodies], data[:, lin_idx], data[:, ang_idx]],
                             axis=2)
            parts += [unscaled[:, js], qd[:, js], force[:, js], xp.reshape(tips, (env.num_envs, -1)),
                      env.last_actions[:, self.action_slices[h]]]
        lin = data[:, self._obj_vel_idx_d[0]]
        ang = data[:, self._obj_vel_idx_d[1]]
        q_obj, q_goal = self.object_quat(env), self.goal_quat(env)
        parts += [self.object_pos(env), q_obj, lin, 0.2 * ang, self._goal_pos_d, q_goal,
                  quat_mul(q_obj, quat_conj(q_goal))]
        return xp.clip(xp.concat(parts, axis=1), -5.0, 5.0)


__all__ = ["HandoverConfig", "HandoverTask", "UserHandoverObject", "PRIVILEGED_DIM", "goal_distance", "goal_reward",
           "quat_about", "random_xy_quat"]
