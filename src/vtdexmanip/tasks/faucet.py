"""Faucet Screwing: turn a faucet's handle one full turn clockwise (seen from above).

The handle sits on a vertical hinge whose axis points down (0, 0, -1), so the joint angle
theta grows when the handle turns clockwise seen from above. Reward (benchmark weights
[0.5, 1, 0.5, 0], no touch gate) per step, each term logged on its own:
    angle        0.5 * min(theta, 7)
    velocity     1.0 * clamp(dtheta, -10, 10)
    tip_height   0.5 * exp(-10 * sum_tips |z_grip - z_tip|)
    success      5 while success is latched
z_grip is the height of the handle's arms. Success: theta > 6 rad (latched). Termination:
theta > 6.15 rad; timeout at 500 steps.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import mujoco
import numpy as np

from ..sim import scene
from ..sim.hand import PAD_NAMES, attach_hand, hand_names
from ..sim.objects.faucets import NUM_ARMS, SEEN_FAUCETS, Faucet, faucets
from ..sim.quat import quat_rotate_inverse
from ..xp import namespace
from .base import EnvConfig, VTDexEnv
from .common import (angle_term, check_placement, mount_homes, part_offsets, place_hands, shift_new_bodies,
                     tip_height_term, top_level_bodies)
from .rotation import RotationTask, turning_state

CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER
CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
BOX = mujoco.mjtGeom.mjGEOM_BOX


@dataclass
class FaucetConfig:
    episode_length: int = 500
    reward_scales: dict[str, float] = field(default_factory=lambda: {
        "angle": 0.5, "velocity": 1.0, "tip_height": 0.5, "action": 0.0, "success": 5.0})
    """Scale of each reward term (the env multiplies and sums them in this order)."""
    angle_cap: float = 7.0
    velocity_clip: float = 10.0
    success_angle: float = 6.0
    terminate_angle: float = 6.15
    handle_damping: float = 0.75
    """Viscous hinge damping (N m s/rad). The original's 0.1 sits on a DOF without a drive; in our contact
    model, random finger jitter then walks the handle past 6 rad in 30-50 % of episodes, and with the task's
    mount 0.5 still lets it in 12 / 6 % (seen / unseen): 0.75 gives 0 % (deviations 39; protocol 1 runs: 0.5)."""
    handle_frictionloss: float = 0.5
    """Dry friction of the hinge (N m); the original's PhysX DOF friction 0.5 taken as MuJoCo frictionloss."""
    frictionloss_solimp: tuple[float, float, float, float, float] = (0.999, 0.999, 0.001, 0.5, 2.0)
    """Impedance of the hinge's friction constraint. With MuJoCo's default (0.9) the light handle creeps
    at about 1.5 rad/s under 60 % of the friction torque; 0.999 makes it hold (creep about 0.03 rad/s)."""
    handle_friction: float = 1.0
    placement: str = "task"
    """"task": one hand mount for every faucet, each faucet at its own offset (`part_offsets`); "object": the
    mount follows each handle (`palm_clearance` above it, knuckles behind its hub), as runs before protocol 2."""
    palm_clearance: float = 0.02
    """Placement "object": palm surface height above the handle's top at the zero pose (m)."""
    handle_top_height: float = 0.16
    """Placement "task": height of the handle's top above the table for a faucet at offset 0 (m)."""
    mount_clearance: float = 0.035
    """Placement "task": palm surface height above `handle_top_height` at the zero pose (m)."""
    mount_knuckle_x: float = -0.02
    """Placement "task": where the index/middle knuckles sit along the fingers, relative to the hinge axis of a
    faucet at offset 0 (m; the seen hubs' mean radius behind it)."""
    offset_half_span: tuple[float, float] = (0.01, 0.015)
    """Placement "task": the seen faucets' offsets (x along the fingers, z) span +-these (m)."""
    offset_unseen_beyond: tuple[float, float] = (0.005, 0.0075)
    """Placement "task": the unseen faucets' offsets lie up to this far beyond the seen span (m)."""
    knuckle_offset: float = 0.0
    """How far the index/middle knuckles sit behind the hub's rear edge (m); the hub's radius plus this
    is their distance behind the hinge axis, so curled fingers land on the hub and the arms."""
    hand_q_interval: float = 0.05
    hand_v_interval: float = 0.1
    hand_root_noise: float = 0.01


@dataclass(frozen=True)
class UserFaucet:
    """A faucet whose handle is a user mesh / MJCF object (see `FaucetTask.user_object`).

    The handle turns about the vertical axis through its bounding-box centre and rests on the
    bonnet of `tap` (a seen faucet whose own handle is not built). Its model layout differs from
    the procedural faucets', so an env runs either user faucets of one file or named faucets.
    """

    name: str
    tap: Faucet
    handle: object  # sim.user_objects.UserObject

    @property
    def half_height(self) -> float:
        return float(self.handle.half_extents[2])

    @property
    def hub_radius(self) -> float:
        """Where the knuckles go: the smaller horizontal half-extent, as for a hub."""
        return float(min(self.handle.half_extents[:2]))

    @property
    def grip_height(self) -> float:
        return self.tap.column_height + self.half_height

    @property
    def handle_top(self) -> float:
        return self.tap.column_height + 2.0 * self.half_height


class FaucetTask(RotationTask):
    sim_outputs = ("site_xpos", "xpos", "xquat")
    name = "faucet"
    gym_id = "VTDex-Faucet-v0"
    title = "Faucet Screwing"
    progress_label = "max handle angle (rad)"
    array_backends = ("numpy", "torch")

    @classmethod
    def default_config(cls) -> FaucetConfig:
        return FaucetConfig()

    def objects(self, split: str) -> tuple[Faucet, ...]:
        return faucets(split)

    def user_object(self, path: str) -> UserFaucet:
        """A faucet with the user's mesh / MJCF object as its handle (mass: the seen handles' 0.15 kg)."""
        from ..sim.user_objects import load_user_object

        tap = SEEN_FAUCETS[0]
        return UserFaucet(name=os.path.basename(path), tap=tap, handle=load_user_object(path, mass=tap.handle_mass))

    # -- scene ------------------------------------------------------------------------------------
    def build_spec(self, obj: Faucet | UserFaucet, env_config: EnvConfig) -> mujoco.MjSpec:
        cfg = self.config
        spec = scene.new_scene(env_config.timestep)
        spec.compiler.degree = False  # angles in this spec are radians (MjSpec's default unit is degrees)
        scene.add_table(spec)
        top = scene.TABLE_HEIGHT
        before = top_level_bodies(spec)
        if isinstance(obj, UserFaucet):
            self._add_tap(spec, obj.tap, top)
            self._add_user_handle(spec, obj, top)
        else:
            self._add_tap(spec, obj, top)
            self._add_handle(spec, obj, top)
        spec.add_exclude(bodyname1="faucet", bodyname2="handle")  # the hub rests on the bonnet
        if cfg.placement == "task":
            tap = obj.tap if isinstance(obj, UserFaucet) else obj
            shift_new_bodies(spec, before, self.placement_shift(obj), "faucet", tap.base_radius)
            pos, quat = scene.palm_down_mount((cfg.mount_knuckle_x, 0.0),
                                              top + cfg.handle_top_height + cfg.mount_clearance)
        else:
            pos, quat = scene.palm_down_mount((-(obj.hub_radius + cfg.knuckle_offset), 0.0),
                                              top + obj.handle_top + cfg.palm_clearance)
        attach_hand(spec, "rh/", pos, quat)
        for pad in PAD_NAMES:  # a contact with the handle (subtree) inside pad i's volume?
            spec.add_sensor(name=f"handle_contact_{pad}", type=mujoco.mjtSensor.mjSENS_CONTACT,
                            objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"rh/robot0:touch_{pad}",
                            reftype=mujoco.mjtObj.mjOBJ_XBODY, refname="handle", intprm=[1, 1, 1])
        ref = np.array([0.0, 0.0, top])
        scene.add_camera(spec, "ego", np.array([0.4, -0.4, 0.5]) + ref, np.array([0.0, 0.0, 0.05]) + ref)
        scene.add_camera(spec, "third", np.array([-0.05, 0.45, 0.45]) + ref, np.array([0.02, 0.0, 0.1]) + ref)
        return spec

    @staticmethod
    def _add_tap(spec: mujoco.MjSpec, f: Faucet, top: float) -> None:
        rgba = list(f.body_rgba)
        friction = [1.0, 0.02, 0.001]
        tap = spec.worldbody.add_body(name="faucet", pos=[0, 0, top])
        tap.add_geom(name="faucet_base", type=CYLINDER, size=[f.base_radius, f.base_height / 2, 0],
                     pos=[0, 0, f.base_height / 2], rgba=rgba, friction=friction)
        bonnet_h = 0.6 * f.column_radius
        column_h = f.column_height - bonnet_h - f.base_height
        tap.add_geom(name="faucet_column", type=CYLINDER, size=[f.column_radius, column_h / 2, 0],
                     pos=[0, 0, f.base_height + column_h / 2], rgba=rgba, friction=friction)
        tap.add_geom(name="faucet_bonnet", type=CYLINDER, size=[1.15 * f.column_radius, bonnet_h / 2, 0],
                     pos=[0, 0, f.column_height - bonnet_h / 2], rgba=rgba, friction=friction)
        d = np.array([math.cos(f.spout_angle), math.sin(f.spout_angle), 0.0])
        tap.add_geom(name="faucet_spout", type=CAPSULE, size=[f.spout_radius, f.spout_length / 2, 0],
                     pos=(d * f.spout_length / 2 + [0, 0, f.spout_height]).tolist(), quat=scene.z_to(d), rgba=rgba,
                     friction=friction)
        tip = d * f.spout_length + [0, 0, f.spout_height - f.outlet_length / 2]
        tap.add_geom(name="faucet_outlet", type=CYLINDER, size=[0.8 * f.spout_radius, f.outlet_length / 2, 0],
                     pos=tip.tolist(), rgba=rgba, friction=friction)

    def _add_handle_body(self, spec: mujoco.MjSpec, z: float) -> mujoco.MjsBody:
        cfg = self.config
        handle = spec.worldbody.add_body(name="handle", pos=[0, 0, z])
        handle.add_joint(name="handle_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, -1],
                         range=[0, 2 * math.pi], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                         damping=cfg.handle_damping, frictionloss=cfg.handle_frictionloss,
                         solimp_friction=list(cfg.frictionloss_solimp))
        return handle

    def _add_user_handle(self, spec: mujoco.MjSpec, f: UserFaucet, top: float) -> None:
        # the user geometry is centred on its bounding box: the body origin is the box centre
        handle = self._add_handle_body(spec, top + f.grip_height)
        f.handle.add_geoms(handle, "user_", condim=4, friction=[self.config.handle_friction, 0.02, 0.001])
        handle.add_site(name="handle_grip", pos=[0, 0, 0], size=[0.004] * 3, group=5)

    def _add_handle(self, spec: mujoco.MjSpec, f: Faucet, top: float) -> None:
        cfg = self.config
        rgba = list(f.handle_rgba)
        friction = [cfg.handle_friction, 0.02, 0.001]
        handle = self._add_handle_body(spec, top + f.column_height)
        # masses split by volume so that the total is handle_mass and the inertia follows the shape
        r0 = 0.5 * f.hub_radius  # arms start inside the hub
        arm_half = 0.5 * (f.arm_length - f.arm_radius - r0)
        hub_vol = math.pi * f.hub_radius ** 2 * f.hub_height
        arm_vol = math.pi * f.arm_radius ** 2 * 2 * arm_half + 4.0 / 3.0 * math.pi * f.arm_radius ** 3
        total = hub_vol + f.num_arms * arm_vol
        handle.add_geom(name="handle_hub", type=CYLINDER, size=[f.hub_radius, f.hub_height / 2, 0],
                        pos=[0, 0, f.hub_height / 2], rgba=rgba, mass=f.handle_mass * hub_vol / total,
                        condim=4, friction=friction)
        for i in range(NUM_ARMS):
            a = f.arm_phase + i * math.pi / 2
            d = np.array([math.cos(a), math.sin(a), 0.0])
            geom = handle.add_geom(name=f"handle_arm{i}", type=CAPSULE, size=[f.arm_radius, arm_half, 0],
                                   pos=(d * (r0 + arm_half) + [0, 0, f.arm_z]).tolist(), quat=scene.z_to(d), rgba=rgba,
                                   mass=f.handle_mass * arm_vol / total, condim=4, friction=friction)
            if i >= f.num_arms:
                scene.hide_geom(geom)
                geom.pos = [0, 0, f.hub_height / 2]
        # a visual stripe along arm 0 so a camera can see the handle turn
        d = np.array([math.cos(f.arm_phase), math.sin(f.arm_phase), 0.0])
        handle.add_geom(name="handle_mark", type=BOX, size=[0.4 * f.hub_radius, 0.0025, 0.0006],
                        pos=(d * 0.45 * f.hub_radius + [0, 0, f.hub_height]).tolist(),
                        quat=[math.cos(f.arm_phase / 2), 0, 0, math.sin(f.arm_phase / 2)], rgba=[1, 1, 1, 1],
                        contype=0, conaffinity=0, mass=0, density=0)
        handle.add_site(name="handle_grip", pos=[0, 0, f.arm_z], size=[0.004] * 3, group=5)

    def placement_shift(self, obj) -> np.ndarray:
        """Where `obj` stands relative to its own build position (x, y, z; m): with placement "task", its
        tabulated offset from the task's reference (the handle's top at `handle_top_height`; a user faucet at
        offset 0); with placement "object", zero (the hand moves instead)."""
        cfg = self.config
        if check_placement(cfg.placement) == "object":
            return np.zeros(3)
        named = not isinstance(obj, UserFaucet)
        dx, dz = (self._offsets(axis)[obj.name] if named else 0.0 for axis in (0, 1))
        return np.array([dx, 0.0, cfg.handle_top_height + dz - obj.handle_top])

    def _offsets(self, axis: int) -> dict[str, float]:
        cfg = self.config
        seen, unseen = ([f.name for f in faucets(s)] for s in ("seen", "unseen"))
        return part_offsets(seen, unseen, cfg.offset_half_span[axis], cfg.offset_unseen_beyond[axis], 201 + axis)

    def setup(self, env: VTDexEnv) -> None:
        m = env.model
        joint = m.joint("handle_hinge")
        self.handle_q, self.handle_d = int(joint.qposadr[0]), int(joint.dofadr[0])
        self.contact_adr = env.on_device(np.array([m.sensor_adr[m.sensor(f"handle_contact_{p}").id]
                                                   for p in PAD_NAMES]))
        self.grip_site = m.site("handle_grip").id
        self.palm_body = m.body(hand_names(env.task.tactile_hand)["palm"]).id
        self.mount_home = mount_homes(env)
        self.grip_z = env.on_device(np.array([
            scene.TABLE_HEIGHT + env.objects[k].grip_height + self.placement_shift(env.objects[k])[2]
            for k in env.object_index]))

    # -- state access -------------------------------------------------------------------------------
    def handle_angle(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qpos[:, self.handle_q]

    def handle_velocity(self, env: VTDexEnv) -> np.ndarray:
        return env.sim.qvel[:, self.handle_d]

    def pads_on_handle(self, env: VTDexEnv) -> np.ndarray:
        """(N, 20) bool: pad i has a contact with the handle (either geom order)."""
        return env.sim["sensordata"][:, self.contact_adr] > 0

    def grip_position(self, env: VTDexEnv) -> np.ndarray:
        return env.sim["site_xpos"][:, self.grip_site]

    # -- reset --------------------------------------------------------------------------------------
    def reset(self, env: VTDexEnv, ids: np.ndarray) -> None:
        cfg = self.config
        env.hand_state_reset(ids, cfg.hand_q_interval, cfg.hand_v_interval)
        place_hands(env, ids, self.mount_home)
        env.hand_root_noise(ids, cfg.hand_root_noise)
        env.sim.qpos[ids, self.handle_q] = 0.0
        env.sim.qvel[ids, self.handle_d] = 0.0

    # -- reward, success, termination -----------------------------------------------------------------
    def reward_terms(self, env: VTDexEnv) -> dict[str, np.ndarray]:
        cfg = self.config
        theta, dtheta = self.handle_angle(env), self.handle_velocity(env)
        return {
            "angle": angle_term(theta, cfg.angle_cap),
            "velocity": velocity_term(dtheta, cfg.velocity_clip),
            "tip_height": tip_height_term(env.tip_positions()[:, :, 2], self.grip_z),
        }

    def angle(self, env: VTDexEnv) -> np.ndarray:
        """The turning angle whose thresholds are success and termination (`RotationTask`): the handle's."""
        return self.handle_angle(env)

    def privileged(self, env: VTDexEnv) -> np.ndarray:
        """theta, 0.2 dtheta, sin, cos, touching, grip point in the palm frame (3), tips - grip point (15)
        (numpy float64, or tensors in the state's dtype)."""
        theta, dtheta = self.handle_angle(env), self.handle_velocity(env)
        grip = self.grip_position(env)
        palm_pos = env.sim["xpos"][:, self.palm_body]
        palm_quat = env.sim["xquat"][:, self.palm_body]
        tips = env.tip_positions()
        xp = namespace(theta)
        return xp.concat([
            *turning_state(theta, dtheta, self.pads_on_handle(env)),
            quat_rotate_inverse(palm_quat, grip - palm_pos),
            xp.reshape(tips - grip[:, None, :], (env.num_envs, -1)),
        ], axis=1)


def velocity_term(dtheta: np.ndarray, clip: float = 10.0) -> np.ndarray:
    """Clamped handle velocity (no touch gate in this task; numpy arrays or torch tensors, vtdexmanip.xp)."""
    return namespace(dtheta).clip(dtheta, -clip, clip)


__all__ = ["FaucetConfig", "FaucetTask", "UserFaucet", "angle_term", "velocity_term", "tip_height_term"]
