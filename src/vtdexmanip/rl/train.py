"""PPO training on `rsl-rl-lib`: presets, run folders, atomic checkpoints and exact resume.

A run lives in ``runs/<task>/<method>/seed<k>/``: ``config.json`` (everything needed to
rerun), TensorBoard events, ``history.jsonl`` (one summary line per iteration),
``checkpoints/model_<it>.pt`` and ``checkpoints/latest.pt`` (written to a temporary file
and renamed, so a crash never leaves a half-written checkpoint), and later ``eval.json``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_torch_save, atomic_write_bytes
from ..atomic import atomic_write_json as _atomic_write_json
from ..models.methods import get_method
from ..tactile import TactileConfig
from ..tasks.base import EnvConfig, VTDexEnv
from ..tasks.registry import make_task
from .adapter import RslRlVecEnv


@dataclass
class PPOPreset:
    num_envs: int
    num_steps_per_env: int
    iterations: int
    hidden_dims: tuple[int, ...]
    num_learning_epochs: int
    num_mini_batches: int
    learning_rate: float = 3e-4
    desired_kl: float = 0.016
    clip_param: float = 0.2
    gamma: float = 0.96
    lam: float = 0.95
    init_std: float = 0.8
    value_loss_coef: float = 2.0
    entropy_coef: float = 0.0
    max_grad_norm: float = 1.0
    save_interval: int = 50


PRESETS: dict[str, PPOPreset] = {
    # the benchmark's settings (facts section 4)
    "paper": PPOPreset(num_envs=200, num_steps_per_env=32, iterations=2500, hidden_dims=(1024, 1024, 512),
                       num_learning_epochs=10, num_mini_batches=4, save_interval=200),
    # a CPU demo that learns visibly within minutes on 2 cores
    "quick": PPOPreset(num_envs=64, num_steps_per_env=32, iterations=300, hidden_dims=(256, 256, 128),
                       num_learning_epochs=5, num_mini_batches=4, save_interval=50),
}


@dataclass
class RunConfig:
    task: str = "bottle_cap"
    method: str = "base"
    seed: int = 0
    preset: str = "quick"
    num_envs: int | None = None
    iterations: int | None = None
    nthread: int = 0
    torch_threads: int = 0
    tactile: dict = field(default_factory=dict)
    out: str | None = None
    max_minutes: float | None = None
    """Stop (with a checkpoint) once this much wall time has passed; resume continues."""
    privileged: bool = True
    """For tasks whose original actor saw privileged state (hand-over): keep feeding it."""
    objects: tuple[str, ...] | None = None
    """Train on these objects (names or user mesh paths) instead of the seen split."""
    camera: str = "ego"
    """Viewpoint of vision methods: ego, arm or third (state-only methods render nothing)."""
    image_size: int | None = None
    """Render size; default 224 (paper) or 112 (quick, encoders see their sin-cos grid recomputed)."""
    render_workers: int = 0
    weights: dict = field(default_factory=dict)
    """Encoder weight files by name (vt_mae, v_mae, t_mae, mvp, voltron, r3m, clip, resnet18)."""
    random_weights: bool = False
    """Build pretrained encoders with random weights (smoke tests only; results are meaningless)."""
    bf16: bool = False
    asymmetric: bool = True
    """The critic also sees the task's privileged state (the actor keeps the benchmark's inputs)."""
    action_ema: float = 1.0
    """Joint-target smoothing factor (1 = off, the benchmark); see EnvConfig.action_ema."""

    def resolved_preset(self) -> PPOPreset:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        p = dataclasses.replace(PRESETS[self.preset])
        if self.preset == "quick" and get_method(self.method).needs_images:
            p.num_envs = 8  # vision on a CPU: a frozen ViT-S sees ~60 images/s at 112x112
        if self.num_envs is not None:
            p.num_envs = self.num_envs
        if self.iterations is not None:
            p.iterations = self.iterations
        return p

    def resolved_image_size(self) -> int:
        if self.image_size is not None:
            return self.image_size
        return 224 if self.preset == "paper" else 112

    def run_dir(self) -> str:
        return self.out or os.path.join("runs", self.task, self.method, f"seed{self.seed}")


def atomic_write_json(path: str, obj: Any) -> None:
    _atomic_write_json(path, obj, default=_json_default)


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o))


def make_env(task_name: str, num_envs: int, seed: int, split: str = "seen", nthread: int = 0,
             tactile: dict | None = None, objects=None, camera: str | None = None, image_size: int = 224,
             render_workers: int = 0, action_ema: float = 1.0) -> VTDexEnv:
    task = make_task(task_name)
    tac = dict(tactile or {})
    if "hysteresis" in tac and tac["hysteresis"] is not None:
        tac["hysteresis"] = tuple(tac["hysteresis"])
    cfg = EnvConfig(num_envs=num_envs, split=split, seed=seed, nthread=nthread, tactile=TactileConfig(**tac),
                    objects=tuple(objects) if objects else None, camera=camera, image_size=image_size,
                    render_workers=render_workers, action_ema=action_ema)
    return VTDexEnv(task, cfg)


def build_run_env(config: "RunConfig", num_envs: int, seed: int, split: str = "seen", tactile: dict | None = None,
                  objects=None):
    """The env, the frozen-feature pipeline and the rsl_rl adapter of a run's method."""
    from ..models.encoders import FeaturePipeline

    method = get_method(config.method)
    size = config.resolved_image_size()
    env = make_env(config.task, num_envs, seed, split, config.nthread,
                   config.tactile if tactile is None else tactile, objects,
                   camera=config.camera if method.needs_images else None, image_size=size,
                   render_workers=config.render_workers, action_ema=config.action_ema)
    pipeline = FeaturePipeline(method, size, config.weights, config.random_weights, config.bf16)
    groups = policy_groups(config.method, type(env.task), config.privileged)
    critic = critic_groups(groups, config.asymmetric)
    vec_groups = list(dict.fromkeys(groups + critic))
    return env, RslRlVecEnv(env, groups=vec_groups, pipeline=pipeline), (groups, critic)


def policy_groups(method_name: str, task_cls, privileged: bool = True) -> list[str]:
    groups = list(get_method(method_name).obs_groups)
    if privileged and getattr(task_cls, "actor_privileged", False):
        groups.append("privileged")
    return groups


def critic_groups(actor_groups: list[str], asymmetric: bool = True) -> list[str]:
    """The critic's groups: the actor's, plus the privileged state when the critic is asymmetric."""
    groups = list(actor_groups)
    if asymmetric and "privileged" not in groups:
        groups.append("privileged")
    return groups


def rsl_train_cfg(preset: PPOPreset, method_name: str, groups: list[str] | None = None,
                  critic: list[str] | None = None) -> dict:
    from rsl_rl.algorithms import PPO
    from rsl_rl.models import MLPModel
    from rsl_rl.modules.distribution import GaussianDistribution

    from .policy import FusionModel

    method = get_method(method_name)
    common = {"class_name": MLPModel, "hidden_dims": list(preset.hidden_dims), "activation": "elu"}
    if method.name != "base":
        common["class_name"] = FusionModel
        common["tactile_encoder"] = "linear" if method.tactile == "linear" else "mlp"
    return {
        "num_steps_per_env": preset.num_steps_per_env,
        "save_interval": preset.save_interval,
        "obs_groups": {"actor": list(groups or method.obs_groups),
                       "critic": list(critic or groups or method.obs_groups)},
        "actor": {**common, "distribution_cfg": {"class_name": GaussianDistribution, "init_std": preset.init_std,
                                                 "std_type": "log"}},
        "critic": dict(common),
        "algorithm": {
            "class_name": PPO, "num_learning_epochs": preset.num_learning_epochs,
            "num_mini_batches": preset.num_mini_batches, "clip_param": preset.clip_param, "gamma": preset.gamma,
            "lam": preset.lam, "value_loss_coef": preset.value_loss_coef, "entropy_coef": preset.entropy_coef,
            "learning_rate": preset.learning_rate, "max_grad_norm": preset.max_grad_norm,
            "use_clipped_value_loss": False, "schedule": "adaptive", "desired_kl": preset.desired_kl,
        },
        "multi_gpu": None,
    }


class Trainer:
    """One PPO run: environment, rsl_rl algorithm, logging and checkpoints."""

    def __init__(self, config: RunConfig, quiet: bool = False):
        self.config = config
        self.preset = config.resolved_preset()
        get_method(config.method)  # fail early on an unknown method
        if config.torch_threads:
            torch.set_num_threads(config.torch_threads)
        self.run_dir = config.run_dir()
        self.ckpt_dir = os.path.join(self.run_dir, "checkpoints")
        os.makedirs(self.ckpt_dir, exist_ok=True)
        torch.manual_seed(config.seed)
        np.random.seed(config.seed)
        self.env, self.vec, (self.groups, self.critic_groups) = build_run_env(
            config, self.preset.num_envs, config.seed, "seen", objects=config.objects)
        from rsl_rl.algorithms import PPO

        self.train_cfg = rsl_train_cfg(self.preset, config.method, self.groups, self.critic_groups)
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # rsl_rl prints the models; keep stdout for results
            self.alg = PPO.construct_algorithm(self.vec.get_observations(), self.vec, self.train_cfg, "cpu")
        self.iteration = 0
        self.quiet = quiet
        self.history_path = os.path.join(self.run_dir, "history.jsonl")

    # -- persistence ---------------------------------------------------------------------------------------
    def config_dict(self) -> dict:
        return {"run": dataclasses.asdict(self.config), "preset": dataclasses.asdict(self.preset),
                "task_config": dataclasses.asdict(self.env.task.config),
                "env": {"timestep": self.env.cfg.timestep, "substeps": self.env.cfg.substeps,
                        "objects": [o.name for o in self.env.objects]}}

    def save(self) -> str:
        state = {
            "format": "vtdexmanip-ppo-1", "task": self.config.task, "method": self.config.method,
            "iteration": self.iteration, "alg": self.alg.save(), "torch_rng": torch.get_rng_state(),
            "env_state": self.env.get_state(), "finished": {k: list(v) for k, v in self.vec.finished.items()},
            "hidden_dims": list(self.preset.hidden_dims),
        }
        path = os.path.join(self.ckpt_dir, f"model_{self.iteration}.pt")
        atomic_torch_save(state, path)
        atomic_torch_save(state, os.path.join(self.ckpt_dir, "latest.pt"))
        return path

    def load(self, path: str) -> None:
        state = load_checkpoint(path)
        if state["task"] != self.config.task or state["method"] != self.config.method:
            raise ValueError(f"checkpoint {path} is for task {state['task']!r} / method {state['method']!r}, "
                             f"not {self.config.task!r} / {self.config.method!r}")
        try:
            self.alg.load(state["alg"], None, strict=True)
        except RuntimeError as err:
            raise ValueError(f"checkpoint {path} does not fit this policy architecture "
                             f"(hidden dims {self.preset.hidden_dims}): {str(err).splitlines()[0]}") from err
        self.iteration = int(state["iteration"])
        torch.set_rng_state(state["torch_rng"])
        self.env.set_state(state["env_state"])
        self.vec._obs = self.vec._to_td(self.env._obs)
        for key, values in state["finished"].items():
            self.vec.finished[key].clear()
            self.vec.finished[key].extend(values)
        # history beyond the checkpoint belongs to a run that did not get saved
        if os.path.exists(self.history_path):
            with open(self.history_path) as fh:
                rows = [json.loads(line) for line in fh if line.strip()]
            kept = [r for r in rows if r["iteration"] <= self.iteration]
            atomic_write_bytes(self.history_path, "".join(json.dumps(r) + "\n" for r in kept).encode())

    # -- the loop ------------------------------------------------------------------------------------------------
    def train(self, iterations: int | None = None) -> list[dict]:
        from torch.utils.tensorboard import SummaryWriter

        total = self.preset.iterations if iterations is None else iterations
        atomic_write_json(os.path.join(self.run_dir, "config.json"), self.config_dict())
        writer = SummaryWriter(self.run_dir)
        rows = []
        progress = _progress(self.quiet)
        task_id = progress.add_task(f"{self.config.task}/{self.config.method}", total=total,
                                    completed=self.iteration) if progress else None
        obs = self.vec.get_observations()
        self.alg.train_mode()
        steps_per_it = self.preset.num_steps_per_env * self.env.num_envs
        started = time.time()
        try:
            if progress:
                progress.start()
            while self.iteration < total:
                t0 = time.time()
                sums: dict[str, float] = {}
                ep_success, ep_progress, ep_return = [], [], []
                with torch.inference_mode():
                    for _ in range(self.preset.num_steps_per_env):
                        actions = self.alg.act(obs)
                        obs, rewards, dones, extras = self.vec.step(actions)
                        self.alg.process_env_step(obs, rewards, dones, extras)
                        for k, v in extras["log"].items():
                            if k.startswith("/reward_terms/"):
                                sums[k] = sums.get(k, 0.0) + v
                        ep = self.env_last_episode()
                        if ep is not None:
                            ep_success += ep["success"].tolist()
                            ep_progress += ep["progress_max"].tolist()
                            ep_return += ep["return"].tolist()
                    t_collect = time.time() - t0
                    self.alg.compute_returns(obs)
                t1 = time.time()
                losses, _stats = self.alg.update()  # rsl-rl-lib 6.x: (losses, statistics)
                t_learn = time.time() - t1
                self.iteration += 1
                fin = self.vec.finished
                row = {
                    "iteration": self.iteration, "env_steps": self.iteration * steps_per_it,
                    "mean_reward": sum(sums.values()) / self.preset.num_steps_per_env,
                    "mean_return": float(np.mean(fin["return"])) if fin["return"] else None,
                    "success_rate": float(np.mean(fin["success"])) if fin["success"] else None,
                    "mean_progress_max": float(np.mean(fin["progress_max"])) if fin["progress_max"] else None,
                    "episodes_this_iteration": len(ep_success),
                    "collect_s": t_collect, "learn_s": t_learn, "learning_rate": self.alg.learning_rate,
                    "action_std": float(self.alg.get_policy().output_std.detach().mean()),
                    "unstable_resets": self.env.unstable_resets,
                    **{f"loss/{k}": float(v) for k, v in losses.items()},
                    **{k.strip("/"): v / self.preset.num_steps_per_env for k, v in sums.items()},
                }
                rows.append(row)
                for key, value in row.items():
                    if key != "iteration" and isinstance(value, (int, float)):
                        writer.add_scalar(_tb_name(key), value, self.iteration)
                with open(self.history_path, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
                out_of_time = (self.config.max_minutes is not None
                               and time.time() - started > 60.0 * self.config.max_minutes)
                if self.iteration % self.preset.save_interval == 0 or self.iteration == total or out_of_time:
                    self.save()
                if progress:
                    progress.update(task_id, completed=self.iteration,
                                    description=_describe(self.config, row))
                if out_of_time:
                    break
        finally:
            if progress:
                progress.stop()
            writer.close()
        return rows

    def env_last_episode(self):
        return self.env._last_episode


def _tb_name(key: str) -> str:
    mapping = {"success_rate": "Train/success_rate", "mean_return": "Train/mean_return",
               "mean_progress_max": "Train/mean_max_progress", "mean_reward": "Train/mean_reward"}
    if key in mapping:
        return mapping[key]
    if key.startswith("reward_terms/"):
        return "Reward/" + key.split("/", 1)[1]
    if key.startswith("loss/"):
        return "Loss/" + key.split("/", 1)[1]
    return "Perf/" + key


def _describe(cfg: RunConfig, row: dict) -> str:
    sr = row["success_rate"]
    pm = row["mean_progress_max"]
    ret = row["mean_return"]
    return (f"{cfg.task}/{cfg.method} ret {ret if ret is None else f'{ret:7.1f}'} "
            f"succ {sr if sr is None else f'{sr:.2f}'} max {pm if pm is None else f'{pm:.2f}'}")


def _progress(quiet: bool):
    if quiet:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn())


def load_checkpoint(path: str) -> dict:
    if os.path.isdir(path):
        path = os.path.join(path, "checkpoints", "latest.pt") if os.path.isdir(os.path.join(path, "checkpoints")) \
            else os.path.join(path, "latest.pt")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path}; train first with `vtdex train ... --out DIR`")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise ValueError(f"checkpoint {path} is unreadable ({type(err).__name__}: {err}); it may be truncated — "
                         "use an earlier checkpoints/model_<it>.pt") from err
    if not isinstance(state, dict) or state.get("format") != "vtdexmanip-ppo-1":
        raise ValueError(f"{path} is not a vtdexmanip PPO checkpoint (missing format tag 'vtdexmanip-ppo-1')")
    return state


def run_config_from_dir(run_dir: str) -> RunConfig:
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} not found: {run_dir} is not a vtdexmanip run folder")
    with open(path) as fh:
        data = json.load(fh)
    cfg = RunConfig(**data["run"])
    cfg.out = run_dir
    return cfg


def train(config: RunConfig, resume: str | None = None, quiet: bool = False) -> Trainer:
    if resume:
        saved = run_config_from_dir(resume)
        if config.iterations is not None:
            saved.iterations = config.iterations
        saved.max_minutes = config.max_minutes
        config = saved
    trainer = Trainer(config, quiet=quiet)
    if resume:
        trainer.load(resume)
    trainer.train()
    return trainer
