"""Domain randomization in the batched env (`vtdex train --dr`), per env and reproducible from the seed.

What is randomized (defaults: the paper's Table 15 and appendix C.2, plus the physical ranges users expect):

* **proprioception** (the 48 observed joint values, after the env's normalisation): additive Gaussian noise
  sigma 0.002 every step plus a *correlated* offset sigma 0.001 drawn per env at each reset;
* **actions** (20, before clipping to [-1, 1]): additive Gaussian sigma 0.05 plus a correlated offset
  sigma 0.015 drawn at reset;
  both noise scales ramp up linearly over the first ``schedule_steps`` = 40,000 policy steps of the batch
  (Table 15's "Linear / 40000"; one step of the batch is one step of every env);
* **tactile**: Gaussian noise sigma 0.1 N on the pad forces before binarization (the paper's ``v3``),
  unless the run already sets a tactile noise;
* **physics**, redrawn per env at every reset, uniform scale factors: object mass (and inertia) of every
  moving object body, sliding friction of every geom (so the friction of every contact pair scales),
  hand joint damping and hand actuator gain (a position actuator's kp, with its bias term);
* optionally **object colours** per episode (``object_colors``, images only; distillation turns it on).

Each env runs its own copy of its object's `MjModel` (`mujoco.batch.Batch.set_models`), so physical
parameters differ per env. The randomizer's generator is seeded from the env seed (its own stream), and
its state (generator, step counter, offsets, drawn factors) is part of `env.get_state()`, so a resumed run
continues bit-identically. `RandomizedEnv.dr_log()` gives the scalars the trainer logs per iteration.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from .base import PROPRIO_CLIP, EnvConfig, Task, VTDexEnv

DR_STREAM = 0x5D2E
"""Extra seed word: the randomizer draws from its own stream, so turning DR on changes no other draw."""

PHYSICAL = ("object_mass", "friction", "joint_damping", "actuator_gain")


@dataclass
class DRConfig:
    proprio_noise: float = 0.002
    proprio_correlated: float = 0.001
    action_noise: float = 0.05
    action_correlated: float = 0.015
    schedule_steps: int = 40000
    """Noise scales grow linearly from 0 to full over this many policy steps of the batch (0: full at once)."""
    tactile_noise: float = 0.1
    """Pad force noise sigma (N) before binarization, used when the run sets no tactile noise of its own."""
    object_mass: tuple[float, float] | None = (0.8, 1.2)
    friction: tuple[float, float] | None = (0.8, 1.2)
    joint_damping: tuple[float, float] | None = (0.7, 1.3)
    actuator_gain: tuple[float, float] | None = (0.85, 1.15)
    object_colors: bool = False
    """A random colour per object geom and episode in rendered images (needs `render_workers` 0)."""

    def validate(self) -> "DRConfig":
        for name in ("proprio_noise", "proprio_correlated", "action_noise", "action_correlated", "tactile_noise"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"domain randomization: {name} must be a finite sigma >= 0, got {v}")
        if int(self.schedule_steps) < 0:
            raise ValueError(f"domain randomization: schedule_steps must be >= 0, got {self.schedule_steps}")
        for name in PHYSICAL:
            rng = getattr(self, name)
            if rng is None:
                continue
            if len(rng) != 2 or not (0 < float(rng[0]) <= float(rng[1])) or not np.isfinite(rng[1]):
                raise ValueError(f"domain randomization: {name} must be a scale range (low, high) with "
                                 f"0 < low <= high, got {rng}")
        return self

    @classmethod
    def from_dict(cls, data: dict | None) -> "DRConfig":
        data = dict(data or {})
        unknown = sorted(set(data) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown domain randomization option(s) {unknown}; known: "
                             f"{[f.name for f in dataclasses.fields(cls)]}")
        for name in PHYSICAL:
            if data.get(name) is not None:
                data[name] = tuple(float(x) for x in data[name])
        return cls(**data).validate()

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _object_bodies(model) -> np.ndarray:
    """Moving bodies that are not the hand (a welded bottle belongs to the world and is left alone)."""
    out = []
    for b in range(1, model.nbody):
        name = model.body(b).name
        if "robot0:" in name or name.endswith("mount") or model.body_weldid[b] == 0:
            continue
        out.append(b)
    return np.array(out, dtype=int)


def _object_geoms(model) -> np.ndarray:
    """Visible geoms of non-hand bodies other than the world (the objects' colours)."""
    out = []
    for g in range(model.ngeom):
        b = model.geom_bodyid[g]
        if b == 0 or "robot0:" in model.body(b).name or "robot0:" in model.geom(g).name:
            continue
        if model.geom_rgba[g, 3] > 0:
            out.append(g)
    return np.array(out, dtype=int)


class RandomizedEnv(VTDexEnv):
    """`VTDexEnv` with domain randomization (see the module docstring); same API and observations."""

    def __init__(self, task: Task, config: EnvConfig | None = None, dr: DRConfig | dict | None = None):
        self.dr = dr if isinstance(dr, DRConfig) else DRConfig.from_dict(dr)
        self.dr.validate()
        config = copy.copy(config) if config is not None else EnvConfig()
        if getattr(config, "backend", "cpu") != "cpu":
            raise ValueError(f"domain randomization (--dr) needs the cpu physics back end (per-env MjModel copies); "
                             f"got backend {config.backend!r}: train with --backend cpu or without --dr")
        if self.dr.tactile_noise > 0 and config.tactile.noise_std == 0:
            config.tactile = dataclasses.replace(config.tactile, noise_std=self.dr.tactile_noise)
        if self.dr.object_colors and config.camera is not None and config.render_workers > 0:
            raise ValueError("domain randomization: object_colors recolours images in this process; use "
                             "render_workers 0 (--render-workers 0) or turn object colours off")
        self.dr_rng = np.random.default_rng([int(config.seed), DR_STREAM])
        self.dr_steps = 0
        super().__init__(task, config)
        n, na, npro = self.num_envs, self.num_actions, self.proprio_dim
        self.proprio_offset = np.zeros((n, npro))
        self.action_offset = np.zeros((n, na))
        self.factors = {name: np.ones(n) for name in PHYSICAL}
        # one model per env (copies of its object's), edited in place at reset and handed to the batch again
        self.env_models = [copy.copy(self.object_models[k]) for k in self.object_index]
        self._base = [self.object_models[k] for k in self.object_index]
        m = self.model
        self._bodies = _object_bodies(m)
        self._hand_dofs = np.asarray(self.hand_dadr)
        self._acts = np.asarray(self.act_ids)
        self._color_geoms = _object_geoms(m)
        self.object_rgba = np.tile(m.geom_rgba[self._color_geoms][None], (n, 1, 1)) if len(self._color_geoms) \
            else np.zeros((n, 0, 4))
        self.sim.set_models(self.env_models)
        if self.renderer is not None and self.dr.object_colors:
            self.renderer.env_geom_rgba = (self._color_geoms, self.object_rgba)

    # -- schedule ------------------------------------------------------------------------------------------
    @property
    def noise_scale(self) -> float:
        steps = int(self.dr.schedule_steps)
        return 1.0 if steps <= 0 else min(1.0, self.dr_steps / steps)

    # -- hooks into the env ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.dr_rng = np.random.default_rng([int(seed), DR_STREAM])
        return super().reset(seed=seed, options=options)

    def step(self, actions):
        a = self._check_actions(actions)
        s = self.noise_scale
        if s > 0 and (self.dr.action_noise > 0 or self.dr.action_correlated > 0):
            noise = self.dr_rng.normal(0.0, self.dr.action_noise, size=a.shape)
            a = a + s * (noise + self.action_offset)
        self.dr_steps += 1
        return super().step(np.clip(a, -1.0, 1.0))

    def _observe(self, ids: np.ndarray | None = None):
        out = super()._observe(ids)
        s = self.noise_scale
        if s > 0 and (self.dr.proprio_noise > 0 or self.dr.proprio_correlated > 0):
            sel = slice(None) if ids is None else ids
            p = out["proprio"]
            noise = self.dr_rng.normal(0.0, self.dr.proprio_noise, size=p.shape)
            out["proprio"] = np.clip(p + s * (noise + self.proprio_offset[sel]), -PROPRIO_CLIP,
                                     PROPRIO_CLIP).astype(np.float32)
        return out

    def _reset_envs(self, ids: np.ndarray) -> None:
        ids = np.asarray(ids)
        if hasattr(self, "env_models"):  # the base __init__ does not reset; reset() and step() do
            self._redraw(ids)
        super()._reset_envs(ids)

    def _redraw(self, ids: np.ndarray) -> None:
        n = len(ids)
        r = self.dr_rng
        self.proprio_offset[ids] = r.normal(0.0, self.dr.proprio_correlated, size=(n, self.proprio_dim))
        self.action_offset[ids] = r.normal(0.0, self.dr.action_correlated, size=(n, self.num_actions))
        for name in PHYSICAL:
            rng = getattr(self.dr, name)
            self.factors[name][ids] = 1.0 if rng is None else r.uniform(rng[0], rng[1], size=n)
        if self.dr.object_colors and len(self._color_geoms):
            self.object_rgba[ids, :, :3] = r.uniform(0.0, 1.0, size=(n, len(self._color_geoms), 3))
        for i in ids:
            self._apply(int(i))
        self.sim.set_models(self.env_models)

    def _apply(self, i: int) -> None:
        m, base, f = self.env_models[i], self._base[i], {k: v[i] for k, v in self.factors.items()}
        b = self._bodies
        if len(b):
            m.body_mass[b] = base.body_mass[b] * f["object_mass"]
            m.body_inertia[b] = base.body_inertia[b] * f["object_mass"]
        m.geom_friction[:, 0] = base.geom_friction[:, 0] * f["friction"]
        m.dof_damping[self._hand_dofs] = base.dof_damping[self._hand_dofs] * f["joint_damping"]
        a = self._acts
        m.actuator_gainprm[a, 0] = base.actuator_gainprm[a, 0] * f["actuator_gain"]
        m.actuator_biasprm[a, 1] = base.actuator_biasprm[a, 1] * f["actuator_gain"]

    # -- logging and state -------------------------------------------------------------------------------------
    def dr_log(self) -> dict[str, float]:
        """Scalars for the training log: the noise scale and the mean / min / max of each physical factor."""
        out = {"dr/noise_scale": self.noise_scale, "dr/steps": float(self.dr_steps)}
        for name, v in self.factors.items():
            if getattr(self.dr, name) is not None:
                out[f"dr/{name}_mean"] = float(v.mean())
                out[f"dr/{name}_min"] = float(v.min())
                out[f"dr/{name}_max"] = float(v.max())
        return out

    def get_state(self):
        state = super().get_state()
        state["dr"] = {"rng": self.dr_rng.bit_generator.state, "steps": self.dr_steps,
                       "proprio_offset": self.proprio_offset.copy(), "action_offset": self.action_offset.copy(),
                       "factors": {k: v.copy() for k, v in self.factors.items()},
                       "object_rgba": self.object_rgba.copy()}
        return state

    def set_state(self, state) -> None:
        dr = state.get("dr")
        if dr is None:
            raise ValueError("this env state was saved without domain randomization; resume the run with the "
                             "options it was trained with (its config.json 'dr')")
        self.dr_rng.bit_generator.state = dr["rng"]
        self.dr_steps = int(dr["steps"])
        self.proprio_offset[:] = dr["proprio_offset"]
        self.action_offset[:] = dr["action_offset"]
        for k, v in dr["factors"].items():
            self.factors[k][:] = v
        self.object_rgba[:] = dr["object_rgba"]
        for i in range(self.num_envs):
            self._apply(i)
        self.sim.set_models(self.env_models)
        super().set_state(state)
