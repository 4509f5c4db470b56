"""In-hand Reorientation: spin an object lying in an upturned palm anticlockwise (seen from above)
by more than 3 rad about the vertical axis, without dropping it. No table.

Scene. The hand is palm-up (mount rotation: fingers along +x, thumb toward -y, palm normal
along +z), its palm face at z = 0.6 m. The object starts 5 mm above the palm (its centre 2.5 -
4 cm above the palm face), 3 cm from the palm box's centre towards the fingers, just short of
the knuckles: there the slightly flexed fingers of the reset pose form a shallow cup. Placed on
the palm's centre, a 6 x 7 cm can on the still hand slid or tipped out in 16 % of resets; 3 cm
further out it stayed put (see "Masses").

Yaw measure. psi is the rotation about world z of the object relative to its reset orientation:
q_rel = q_obj * q_init^-1 is split into swing and twist about world z, whose angle is
2 atan2(q_rel_z, q_rel_w) (this split is exact, has no Euler-order dependence and does not jump
when the object tilts); each step's change of that angle is wrapped to (-pi, pi] and added up,
so psi is continuous and can pass pi (turns of more than half a revolution count). It is
undefined only for a swing near 180 degrees, far beyond the 60 degree tilt reset. psi > 0 is
anticlockwise seen from above.

Reward (facts 2.5, with psi the accumulated yaw), each term logged on its own:
    distance    -10 * d_xy                          (object xy to its reset xy)
    yaw          clamp(psi, -pi, pi)                (`yaw_reward="abs"`: min(|psi|, pi), the original's |psi|)
    action      -0.0002 * sum(a^2)
    tip_height   0.25 * exp(-10 * sum_tips |z_obj - z_tip|)
    spin         clamp(omega_z, -10, 10)
    success      250 on the success step
The original rewards |psi| (an Euler angle, bounded by pi) and counts |psi| > 3 as success. Here
success is anticlockwise only (psi > 3), so the default yaw term is signed; the accumulated psi
is unbounded, so either variant is capped at pi (otherwise turning clockwise forever would pay).

Success psi > 3 rad ends the episode (terminated); so do d_xy > 0.04, a tilt of the object's z
axis beyond 60 degrees, and a drop (object centre more than 5 cm below the palm face; the
original's |z - z_goal| >= 0.24 fires only after a 24 cm fall). 600 steps is a truncation.

Masses. The paper's objects weigh 0.5 - 1.5 kg; we checked what the palm-up hand holds.
"Survive" below = no drop, no drift > 4 cm and no tilt > 60 degrees in 300 steps (5 s).

1. One primitive on the palm (32 simulations each, 6 cm cube / 6.6 cm ball / 6 x 7 cm can),
   object 3 cm towards the fingers: with the hand held at its reset pose a 1 kg cube survives
   100 % and a 1 kg can 91 %; balls roll off at any mass. Under uniform random actions
   0.1 / 0.5 / 1.0 kg survive 78 / 81 / 59 % (cube) and 44 / 94 / 75 % (can). On the palm's
   centre instead, the 1 kg cube survived random actions in 0 % (it drifted off).
2. This task's ten seen objects (40 - 80 simulations, 4 - 8 per object), all at one mass:

       mass     held still   random actions   dropped
       0.1 kg      90 %          35 %           0 %
       0.5 kg      90 %          60 %           0 %
       1.0 kg      80 %          60 %           0 %
       1.5 kg      68 %          39 %           0 %

So the hand holds a 1 kg object for 300 random-action steps without dropping it (objects leave
by drift or tilt first, which a policy can prevent; light objects are flicked off more often),
but at 1.5 kg the wrist (kp 5, 4.8 N m) and fingers (kp 1, 0.9 N m) sag and a still hand loses a
third of the objects. We therefore use the lower half of the paper's range, 0.5 - 1.0 kg
(`MASS_RANGE`), spread over the objects in the order of their real masses;
`InHandReorientConfig.mass_scale` rescales them.

Objects are the table task's family (`sim.objects.shapes.ShapeObject`), scaled so that their
largest extent is at most 7 cm (they must fit on a 9 x 10 cm palm), with the same seen /
unseen split and the same fixed geom layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import attach_hand
from ..sim.objects.shapes import OBJECT_FRICTION, ShapeObject, add_object_body, shape_objects
from ..sim.quat import quat_conj, quat_mul, tilt_cos, yaw_quat
from ..sim.user_objects import UserObject, load_user_object
from ..xp import float_array, namespace
from .base import EnvConfig, Task, VTDexEnv
from .common import (PALM_CENTER, FreeObjectState, distance_term, mount_pose, spin_term,
                     tip_height_term)

PALM_UP_ROT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # fingers +x, thumb -y, palm +z
PALM_HEIGHT = 0.6
PAD_PROUD = 0.003  # the palm's pads stand this far above its collision box
MAX_SIZE = 0.07
MASS_RANGE = (0.5, 1.0)


def twist_angle(q: np.ndarray) -> np.ndarray:
    """Angle in (-pi, pi] of the twist of rotation q (w, x, y, z) about world z (swing-twist split)."""
    xp = namespace(q)
    q = float_array(q, xp)
    angle = 2.0 * xp.atan2(q[..., 3], q[..., 0])
    return wrap_angle(angle)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """`a` wrapped to (-pi, pi] (numpy arrays or torch tensors, vtdexmanip.xp; numpy: float64)."""
    xp = namespace(a)
    return np.pi - xp.remainder(np.pi - float_array(a, xp), 2.0 * np.pi)


@lru_cache(maxsize=None)
def inhand_objects(split: str, max_size: float = MAX_SIZE, mass_range: tuple[float, float] = MASS_RANGE
                   ) -> tuple[ShapeObject, ...]:
    """The family of `split` at palm size: scaled to at most `max_size`, masses spread over `mass_range`.

    Masses follow the objects' real-world mass order (heaviest real object gets the top of the range)."""
    base = shape_objects(split)
    order = np.argsort(np.argsort([o.mass for o in base], kind="stable"), kind="stable")
    lo, hi = mass_range
    out = []
    for o, rank in zip(base, order):
        factor = min(1.0, max_size / (2.0 * float(np.max(o.half_extents))))
        mass = lo + (hi - lo) * rank / max(1, len(base) - 1)
        out.append(o.scaled(factor, mass=round(mass, 3)).validate())
    return tuple(out)


# -- reward terms (shared ones are in tasks/common.py) -------------------------------------------------------
def yaw_term(psi: np.ndarray, mode: str = "signed", cap: float = math.pi) -> np.ndarray:
    """The yaw progress reward: clamp(psi, -cap, cap) ("signed") or min(|psi|, cap) ("abs")."""
    xp = namespace(psi)
    psi = float_array(psi, xp)
    if mode == "signed":
        return xp.clip(psi, -cap, cap)
    if mode == "abs":
        return xp.clip(xp.abs(psi), max=cap)  # numpy: the same values as np.minimum(|psi|, cap)
    raise ValueError(f"yaw_reward must be 'signed' or 'abs', got {mode!r}")


@dataclass
class InHandReorientConfig:
    episode_length: int = 600
    reward_scales: dict[str, float] = field(default_factory=lambda: {
        "distance": 10.0, "yaw": 1.0, "action": 0.0002, "tip_height": 0.25, "spin": 1.0, "success": 250.0})
    """Scale of each reward term (the env multiplies and sums them in this order)."""
    solver_iterations: int = scene.FREE_OBJECT_ITERATIONS
    """Newton iterations (line search: `solver_ls_iterations`); fewer leave spurious spins (sim/scene.py)."""
    solver_ls_iterations: int = scene.FREE_OBJECT_LS_ITERATIONS
    yaw_reward: str = "signed"
    spin_clip: float = 10.0
    success_yaw: float = 3.0
    """rad: psi above this (anticlockwise from above) is success."""
    max_drift: float = 0.04
    """m: d_xy above this ends the episode."""
    max_tilt_deg: float = 60.0
    drop_margin: float = 0.05
    """m: the object's centre this far below the palm face counts as dropped."""
    xy_noise: float = 0.01
    friction: float = OBJECT_FRICTION
    object_offset: float = 0.03
    """m: object start beyond the palm box's centre, towards the fingers."""
    start_gap: float = 0.005
    """m: the object starts this far above the palm's pads."""
    mass_scale: float = 1.0
    hand_q_interval: float = 0.2
    hand_v_interval: float = 0.0
    ego_eye: tuple[float, float, float] = (0.14, 0.17, 0.24)
    ego_lookat: tuple[float, float, float] = (0.0, 0.0, 0.0)
    third_eye: tuple[float, float, float] = (0.12, -0.24, 0.16)
    third_lookat: tuple[float, float, float] = (-0.01, 0.0, 0.0)
    """Cameras, relative to the point 3 cm above the palm under the object. The facts' ego camera
    (eye (0.3, 0.3, 0.4), lookat (0.22, 0, 0.05) relative to (0, 0, 0.7)) views the hand from 0.47 m;
    ours keeps its direction (from the +x, +y side, above) but sits at 0.33 m so the object fills
    more of a 224 px image."""


class InHandReorientTask(FreeObjectState, Task):
    name = "inhand_reorient"
    gym_id = "VTDex-InHandReorient-v0"
    title = "In-hand Reorientation"
    progress_label = "max yaw psi (rad)"
    array_backends = ("numpy", "torch")
    reward_only_fields = ("reward_scales", "spin_clip")

    @classmethod
    def default_config(cls) -> InHandReorientConfig:
        return InHandReorientConfig()

    def objects(self, split: str) -> tuple[ShapeObject, ...]:
        objs = inhand_objects(split)
        k = self.config.mass_scale
        return objs if k == 1.0 else tuple(o.scaled(1.0, mass=o.mass * k) for o in objs)

    def user_object(self, path: str) -> UserObject:
        return load_user_object(path)

    # -- scene ------------------------------------------------------------------------------------
    def palm_point(self) -> np.ndarray:
        """World point on the palm face under the object's start."""
        return np.array([0.0, 0.0, PALM_HEIGHT])

    def mount_pose(self) -> tuple[np.ndarray, np.ndarray]:
        local = PALM_CENTER + np.array([0.0, 0.0, self.config.object_offset])
        return mount_pose(PALM_UP_ROT, local, self.palm_point())

    def object_start(self, obj) -> np.ndarray:
        return self.palm_point() + [0.0, 0.0, PAD_PROUD + self.config.start_gap + float(obj.half_extents[2])]

    def build_spec(self, obj, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep, iterations=cfg.solver_iterations,
                               ls_iterations=cfg.solver_ls_iterations)
        spec.stat.center = list(self.palm_point())
        start = self.object_start(obj)
        add_object_body(spec, obj, start, cfg.friction)
        spec.worldbody.add_body(name="goal", pos=list(start), mocap=True)
        spec.worldbody.add_body(name="yaw_track", pos=[0.0, 0.0, 0.0], mocap=True)
        pos, quat = self.mount_pose()
        attach_hand(spec, "rh/", pos, quat)
        ref = self.palm_point() + [0.0, 0.0, 0.03]
        scene.add_camera(spec, "ego", np.array(cfg.ego_eye) + ref, np.array(cfg.ego_lookat) + ref)
        scene.add_camera(spec, "third", np.array(cfg.third_eye) + ref, np.array(cfg.third_lookat) + ref)
        return spec

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("object_joint")
        self.obj_q = int(m.jnt_qposadr[joint.id])
        self.obj_d = int(m.jnt_dofadr[joint.id])
        self.goal_mocap = int(m.body_mocapid[m.body("goal").id])
        self.track_mocap = int(m.body_mocapid[m.body("yaw_track").id])
        self._sim = env.sim
        self.start_pos = np.array([self.object_start(env.objects[k]) for k in env.object_index])
        self._start_pos_r = env.reset_constant(self.start_pos)  # where the reset code reads it (float64)
        self.drop_z = self.palm_point()[2] - self.config.drop_margin

    # Per-env task state is kept in two geom-less mocap bodies so that it is part of the saved
    # simulation state (exact resume): "goal" holds the reset position and orientation (the
    # reference of psi), "yaw_track" holds psi and the last twist angle in its x and y.
    @property
    def goal_pos(self) -> np.ndarray:
        return self._sim.mocap_pos[:, self.goal_mocap]

    @property
    def init_quat(self) -> np.ndarray:
        return self._sim.mocap_quat[:, self.goal_mocap]

    @property
    def psi(self) -> np.ndarray:
        """(N,) view of the accumulated yaw; read `yaw(env)` for the value of the current state."""
        return self._sim.mocap_pos[:, self.track_mocap, 0]

    @property
    def _twist(self) -> np.ndarray:
        return self._sim.mocap_pos[:, self.track_mocap, 1]

    # -- state access -------------------------------------------------------------------------------
    def yaw(self, env: VTDexEnv) -> np.ndarray:
        """psi: accumulated twist about world z since the reset (see the module docstring).

        Idempotent: each call adds the wrapped change of the twist angle since the previous call, so
        reading it several times per step is harmless; between two calls the object must turn by
        less than pi (at 60 Hz that is 188 rad/s)."""
        twist = twist_angle(quat_mul(self.object_quat(env), quat_conj(self.init_quat)))
        psi, last = self.psi, self._twist
        psi += wrap_angle(twist - last)
        last[:] = twist
        return namespace(psi).asarray(psi, copy=True)

    # -- reset --------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        n = len(ids)  # numpy ids, or with array_backend "torch" a device index tensor (vtdexmanip.xp)
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval)
        noise = env.cfg.reset_noise
        xy = cfg.xy_noise * env.uniform(-1.0, 1.0, (n, 2)) if noise else env.reset_zeros((n, 2))
        yaw = env.uniform(-math.pi, math.pi, (n,)) if noise else env.reset_zeros((n,))
        pos = self._start_pos_r[ids]  # a copy (index array)
        pos[:, :2] += xy
        quat = yaw_quat(yaw)
        env.sim.qpos[ids, self.obj_q:self.obj_q + 3] = env.to_state(pos)
        env.sim.qpos[ids, self.obj_q + 3:self.obj_q + 7] = env.to_state(quat)
        env.sim.qvel[ids, self.obj_d:self.obj_d + 6] = 0.0
        sim = env.sim
        sim.mocap_pos[ids, self.goal_mocap] = env.to_state(pos)
        sim.mocap_quat[ids, self.goal_mocap] = env.to_state(quat)
        sim.mocap_pos[ids, self.track_mocap, 0] = 0.0
        sim.mocap_pos[ids, self.track_mocap, 1] = 0.0

    # -- reward, success, termination -----------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        return {
            "distance": distance_term(self.xy_distance(env)),
            "yaw": yaw_term(self.yaw(env), cfg.yaw_reward),
            "tip_height": tip_height_term(env.tip_positions()[:, :, 2], self.object_pos(env)[:, 2]),
            "spin": spin_term(self.object_angvel(env)[:, 2], cfg.spin_clip),
        }

    def success(self, env: VTDexEnv) -> np.ndarray:
        return self.yaw(env) > self.config.success_yaw

    def drifted(self, env: VTDexEnv) -> np.ndarray:
        return self.xy_distance(env) > self.config.max_drift

    def tilted(self, env: VTDexEnv) -> np.ndarray:
        return tilt_cos(self.object_quat(env)) <= math.cos(math.radians(self.config.max_tilt_deg))

    def dropped(self, env: VTDexEnv) -> np.ndarray:
        return self.object_pos(env)[:, 2] < self.drop_z

    def terminated(self, env: VTDexEnv) -> np.ndarray:
        return env.success_buf | self.success(env) | self.drifted(env) | self.tilted(env) | self.dropped(env)

    def progress(self, env: VTDexEnv) -> np.ndarray:
        return self.yaw(env)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """Object pos - reset pos (3), object quat (4), linear velocity (3), 0.2 x angular velocity (3),
        reset quat (the reference of psi, 4), psi (1): 18 values (numpy float64, or tensors in the state's dtype)."""
        pos = self.object_pos(env)
        return namespace(pos).concat([
            pos - self.goal_pos, self.object_quat(env), self.object_linvel(env),
            0.2 * self.object_angvel(env), self.init_quat, self.yaw(env)[:, None],
        ], axis=1)


__all__ = ["InHandReorientConfig", "InHandReorientTask", "inhand_objects", "twist_angle", "wrap_angle", "yaw_term",
           "MASS_RANGE", "PALM_UP_ROT"]
