"""`vtdex export RUN_DIR --format onnx|torchscript`: a trained policy as one self-contained file.

The file maps what a robot measures to what it commands, with everything in between inside the graph:

    inputs   joint_pos (B, J) rad, joint_vel (B, J) rad/s   the hand joints in the env's order
             tactile (B, 20) 0/1 bits                        (tactile methods)
             image (B, S, S, 3) uint8 RGB                     (vision methods; S = the run's image size)
             privileged (B, P)                                (only actors that read privileged state)
    inside   the env's observation normalisation (joint angles to [-1, 1] over their ranges, velocities x 0.2,
             clipped to +-5), the method's frozen encoder (ViT / ResNet / CLIP / ...) and its image
             normalisation, the actor's own observation normaliser and MLP, the deterministic (mean) action
    outputs  actions (B, A) in the policy's units; targets (B, A) joint targets in actuator units
             (actions clipped to [-1, 1] and mapped onto the actuators' control ranges)

The run's metadata (task, method, iteration, image size, camera, joint and actuator names, ranges,
policy rate, the tactile threshold it was trained with, action smoothing) is stored inside the file: ONNX
``metadata_props["vtdexmanip"]``, TorchScript extra file ``vtdexmanip.json``. `load_exported` reads
either back. Frozen encoders run in fp32 in the exported graph (``--bf16`` affects training only).
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import numpy as np
import torch
import torch.nn as nn

from ..atomic import atomic_path
from ..models.encoders import frozen_features
from ..rl.checkpointing import load_checkpoint, load_policy
from ..rl.run_config import run_config_from_dir
from ..rl.train import Trainer
from ..sim.hand import hand_names
from ..tasks.base import PROPRIO_CLIP, VEL_SCALE

FORMATS = ("onnx", "torchscript")
META_KEY = "vtdexmanip"
EXPORT_VERSION = 1


class _Features(nn.Module):
    """The frozen part of a method's observation pipeline (`models.encoders.FeaturePipeline`) on tensors."""

    def __init__(self, pipeline, image_size: int):
        super().__init__()
        self.vt, self.v, self.t, self.backbone = pipeline.vt, pipeline.v, pipeline.t, pipeline.backbone
        self.image_size = image_size

    def forward(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = dict(obs)
        out.update(frozen_features(self, obs.get("image"), obs.get("tactile")))
        return out


class DeployablePolicy(nn.Module):
    """Raw sensor tensors -> (actions, joint targets); the module that is exported."""

    def __init__(self, actor: nn.Module, pipeline, env, input_names: list[str], image_size: int):
        super().__init__()
        self.actor = actor
        self.features = _Features(pipeline, image_size)
        self.input_names = list(input_names)
        self.register_buffer("lo", torch.as_tensor(env.hand_lo, dtype=torch.float32))
        self.register_buffer("hi", torch.as_tensor(env.hand_hi, dtype=torch.float32))
        self.register_buffer("ctrl_lo", torch.as_tensor(env.ctrl_lo, dtype=torch.float32))
        self.register_buffer("ctrl_hi", torch.as_tensor(env.ctrl_hi, dtype=torch.float32))

    def proprio(self, joint_pos: torch.Tensor, joint_vel: torch.Tensor) -> torch.Tensor:
        unscaled = (2.0 * joint_pos - self.hi - self.lo) / (self.hi - self.lo)
        return torch.clamp(torch.cat([unscaled, VEL_SCALE * joint_vel], dim=-1), -PROPRIO_CLIP, PROPRIO_CLIP)

    def forward(self, *inputs: torch.Tensor):
        named = dict(zip(self.input_names, inputs))
        obs = {"proprio": self.proprio(named["joint_pos"], named["joint_vel"])}
        for key in ("tactile", "image", "privileged"):
            if key in named:
                obs[key] = named[key]
        actions = self.actor(self.features(obs))
        targets = self.ctrl_lo + 0.5 * (torch.clamp(actions, -1.0, 1.0) + 1.0) * (self.ctrl_hi - self.ctrl_lo)
        return actions, targets


def _input_names(groups: list[str], needs_images: bool) -> list[str]:
    names = ["joint_pos", "joint_vel"]
    if "tactile" in groups or "tac_feat" in groups or "vt_feat" in groups:
        names.append("tactile")
    if needs_images:
        names.append("image")
    if "privileged" in groups:
        names.append("privileged")
    return names


def build_deployable(run_dir: str, checkpoint: str | None = None):
    """(DeployablePolicy in eval mode, metadata dict, the Trainer it was built from) for a run folder."""
    cfg = run_config_from_dir(run_dir)
    path = checkpoint or run_dir
    try:
        state = load_checkpoint(path)
    except FileNotFoundError as err:
        raise FileNotFoundError(f"cannot export {run_dir}: it has no checkpoint ({err}); train it first "
                                f"(`vtdex train --resume {run_dir}` continues it) or name one with --checkpoint "
                                f"RUN_DIR/checkpoints/model_<it>.pt") from None
    if state["task"] != cfg.task or state["method"] != cfg.method:
        raise ValueError(f"checkpoint {path} is for {state['task']!r} / {state['method']!r}, but the run {run_dir} "
                         f"is {cfg.task!r} / {cfg.method!r}")
    import contextlib
    import io

    with contextlib.redirect_stderr(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        trainer = Trainer(dataclasses.replace(cfg, num_envs=1, render_workers=0, dr=None), quiet=True)
    load_policy(trainer.alg, state)
    actor = trainer.alg.get_policy()
    actor.eval()
    env = trainer.env
    from ..models.methods import get_method

    method = get_method(cfg.method)
    size = cfg.resolved_image_size()
    names = _input_names(trainer.groups, method.needs_images)
    module = DeployablePolicy(actor, trainer.vec.pipeline, env, names, size).eval()
    hands = [hand_names(p) for p in env.task.hand_prefixes]
    shapes = {"joint_pos": [len(env.hand_qadr)], "joint_vel": [len(env.hand_qadr)], "tactile": [20],
              "image": [size, size, 3], "privileged": [env.privileged_dim]}
    meta = {
        "format": "vtdexmanip-policy", "version": EXPORT_VERSION, "task": cfg.task, "method": cfg.method,
        "run": os.path.abspath(run_dir), "iteration": int(state["iteration"]),
        "inputs": {n: shapes[n] for n in names}, "outputs": ["actions", "targets"],
        "image_size": size if method.needs_images else None, "camera": cfg.camera if method.needs_images else None,
        "joint_names": [j for h in hands for j in h["joints"]],
        "actuator_names": [a for h in hands for a in h["actuators"]],
        "joint_lo": env.hand_lo.tolist(), "joint_hi": env.hand_hi.tolist(),
        "ctrl_lo": env.ctrl_lo.tolist(), "ctrl_hi": env.ctrl_hi.tolist(),
        "policy_dt": env.policy_dt, "action_ema": cfg.action_ema,
        "tactile_threshold_n": float(env.cfg.tactile.threshold),
        "tactile_hysteresis_n": list(env.cfg.tactile.hysteresis) if env.cfg.tactile.hysteresis else None,
        "dr": cfg.dr, "distilled_from": _distilled_from(run_dir),
    }
    return module, meta, trainer


def _distilled_from(run_dir: str):
    path = os.path.join(run_dir, "config.json")
    with open(path) as fh:
        data = json.load(fh)
    return (data.get("distill") or {}).get("teacher")


def example_inputs(meta: dict, batch: int = 1) -> tuple[torch.Tensor, ...]:
    out = []
    for name, shape in meta["inputs"].items():
        if name == "image":
            out.append(torch.zeros((batch, *shape), dtype=torch.uint8))
        else:
            out.append(torch.zeros((batch, *shape), dtype=torch.float32))
    return tuple(out)


def export_run(run_dir: str, fmt: str = "onnx", out: str | None = None, checkpoint: str | None = None) -> str:
    """Write the run's policy as one ONNX or TorchScript file (default RUN_DIR/export/policy.onnx|.pt)."""
    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {FORMATS}, got {fmt!r}")
    module, meta, trainer = build_deployable(run_dir, checkpoint)
    trainer.env.close()
    out = out or os.path.join(run_dir, "export", "policy.onnx" if fmt == "onnx" else "policy.pt")
    args = example_inputs(meta, batch=2)
    names = list(meta["inputs"])
    text = json.dumps(meta)
    with torch.no_grad(), atomic_path(out) as tmp:
        if fmt == "onnx":
            import onnx

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the TorchScript-based exporter is deprecated but exact and fast
                torch.onnx.export(module, args, str(tmp), input_names=names, output_names=["actions", "targets"],
                                  dynamic_axes={n: {0: "batch"} for n in names + ["actions", "targets"]},
                                  opset_version=17, dynamo=False)
            model = onnx.load(str(tmp))
            entry = model.metadata_props.add()
            entry.key, entry.value = META_KEY, text
            onnx.checker.check_model(model)
            onnx.save(model, str(tmp))
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                traced = torch.jit.trace(module, args, check_trace=False)
            torch.jit.save(traced, str(tmp), _extra_files={f"{META_KEY}.json": text})
    return out


class ExportedPolicy:
    """An exported policy file run with onnxruntime (``.onnx``) or TorchScript (``.pt``): numpy in, numpy out."""

    def __init__(self, path: str, threads: int = 1):
        if not os.path.isfile(path):
            raise FileNotFoundError(f"no exported policy at {path}; write one with `vtdex export RUN_DIR`")
        self.path = path
        if path.endswith(".onnx"):
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = threads
            opts.inter_op_num_threads = 1
            self._sess = ort.InferenceSession(path, sess_options=opts, providers=["CPUExecutionProvider"])
            text = self._sess.get_modelmeta().custom_metadata_map.get(META_KEY)
            self.kind = "onnx"
        else:
            files = {f"{META_KEY}.json": ""}
            self._module = torch.jit.load(path, map_location="cpu", _extra_files=files)
            self._module.eval()
            text = files[f"{META_KEY}.json"] or None
            self.kind = "torchscript"
        if not text:
            raise ValueError(f"{path} is not a vtdexmanip policy export (no '{META_KEY}' metadata); "
                             "write it with `vtdex export RUN_DIR`")
        self.meta = json.loads(text)
        self.input_names = list(self.meta["inputs"])

    def __call__(self, **inputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        missing = [n for n in self.input_names if n not in inputs]
        if missing:
            raise ValueError(f"{self.path} needs inputs {self.input_names}; missing {missing}")
        feeds = {}
        for n in self.input_names:
            x = np.asarray(inputs[n])
            want = tuple(self.meta["inputs"][n])
            if x.ndim != len(want) + 1 or tuple(x.shape[1:]) != want:
                raise ValueError(f"input {n!r} must have shape (batch, {', '.join(map(str, want))}), got {x.shape}")
            feeds[n] = x.astype(np.uint8 if n == "image" else np.float32, copy=False)
        if self.kind == "onnx":
            actions, targets = self._sess.run(["actions", "targets"], feeds)
            return actions, targets
        with torch.no_grad():
            actions, targets = self._module(*[torch.from_numpy(np.ascontiguousarray(feeds[n]))
                                              for n in self.input_names])
        return actions.numpy(), targets.numpy()


def parity_rollout(run_dir: str, exported: str, steps: int = 50, num_envs: int = 8, seed: int = 7) -> dict:
    """Roll out the run's torch actor (mean action) for `steps` policy steps in `num_envs` envs, feed the
    same raw sensor values (joint angles / velocities, tactile bits, frames, privileged state) to the
    exported file and compare: ``{"torch": (steps*envs, A), "exported": ..., "max_abs_diff": float, ...}``."""
    from ..rl.checkpointing import load_policy as load_run_policy
    from ..rl.env_factory import build_run_env

    cfg = dataclasses.replace(run_config_from_dir(run_dir), array_backend="numpy")  # raw feeds read host state
    policy = ExportedPolicy(exported)
    env, vec, _ = build_run_env(cfg, num_envs, seed, dr=False)
    actor = load_run_policy(run_dir, obs=vec.get_observations(), num_actions=env.num_actions, config=cfg)
    obs = vec.get_observations()
    want, got = [], []
    try:
        with torch.inference_mode():
            for _ in range(steps):
                a = actor(obs)
                raw = env.observations
                feeds = {"joint_pos": env.sim.qpos[:, env.hand_qadr], "joint_vel": env.sim.qvel[:, env.hand_dadr]}
                feeds.update({k: raw[k] for k in ("tactile", "image", "privileged") if k in policy.input_names})
                actions, _ = policy(**{k: feeds[k] for k in policy.input_names})
                want.append(a.numpy().copy())
                got.append(actions)
                obs, *_ = vec.step(a)
    finally:
        env.close()
    want_a, got_a = np.concatenate(want), np.concatenate(got)
    diff = np.abs(want_a - got_a)
    return {"run": run_dir, "exported": exported, "kind": policy.kind, "steps": steps, "num_envs": num_envs,
            "torch": want_a, "exported_actions": got_a, "max_abs_diff": float(diff.max()),
            "mean_abs_diff": float(diff.mean())}
