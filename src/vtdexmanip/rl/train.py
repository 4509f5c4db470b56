"""PPO training on `rsl-rl-lib`: presets, run folders, atomic checkpoints and exact resume.

A run lives in ``runs/<task>/<method>/seed<k>/``: ``config.json`` (everything needed to
rerun), TensorBoard events, ``history.jsonl`` (one summary line per iteration),
``checkpoints/model_<it>.pt`` and ``checkpoints/latest.pt`` (written to a temporary file
and renamed, so a crash never leaves a half-written checkpoint), and later ``eval.json``.

``latest.pt`` is also rewritten at least every ``RunConfig.checkpoint_minutes`` of wall time and
when SIGINT / SIGTERM arrives (the current iteration is finished first), so a killed run loses at
most those minutes. Checkpoints hold tensors and plain Python values only and are read with
``weights_only`` (``vtdexmanip.safe_load``): a file with pickled code in it is refused.
An existing run folder is never overwritten: :func:`train` refuses it unless resuming, or moves it
aside with ``overwrite=True``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_torch_save, atomic_write_bytes
from ..atomic import atomic_write_json as _atomic_write_json
from ..models.methods import get_method
from ..safe_load import from_plain, safe_torch_load, to_plain
from ..sim.user_objects import check_file_hashes, file_hashes, resolve_object_specs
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


# The original's per-task PPO schedule (config/algos/ppo/*.yaml): iterations, epochs, checkpoint cadence.
PAPER_TASK_OVERRIDES: dict[str, dict] = {
    "bottle_cap": {"iterations": 2500, "num_learning_epochs": 10, "save_interval": 200},
    "faucet": {"iterations": 2100, "num_learning_epochs": 10, "save_interval": 200},
    "lever": {"iterations": 6000, "num_learning_epochs": 10, "save_interval": 100},
    "table_reorient": {"iterations": 5100, "num_learning_epochs": 5, "save_interval": 500},
    "inhand_reorient": {"iterations": 5100, "num_learning_epochs": 10, "save_interval": 400},
    "handover": {"iterations": 2200, "num_learning_epochs": 5, "save_interval": 200},
}
PAPER_SIXTEEN_MINIBATCHES = ("v_resnet18", "vt_resnet18")
"""The two ResNet18 methods use 16 minibatches in the original (4 elsewhere)."""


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
    checkpoint_minutes: float | None = 2.0
    """Rewrite checkpoints/latest.pt at least this often (wall time; None or 0: only every save_interval)."""
    privileged: bool = True
    """For tasks whose original actor saw privileged state (hand-over): keep feeding it."""
    objects: tuple[str, ...] | None = None
    """Train on these objects (names or user files PATH[@SCALE]) instead of the seen split; `train` stores
    user paths absolute."""
    object_files: dict = field(default_factory=dict)
    """sha256 of every file the user objects are read from ({absolute path: hex}), recorded by `train`
    at the start of a run and checked on resume, eval and view (`sim.user_objects.check_file_hashes`)."""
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
    backend: str = "cpu"
    """Physics back end: cpu (C MuJoCo) or warp (MuJoCo Warp); see EnvConfig.backend."""
    device: str | None = None
    """Warp device of the warp back end (cpu, cuda:0; None: Warp's default)."""
    dr: dict | None = None
    """Domain randomization of the training env (`vtdex train --dr`): a `sim2real.randomization.DRConfig`
    as a dict; None = off. Evaluation runs without it."""

    def resolved_preset(self) -> PPOPreset:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        p = dataclasses.replace(PRESETS[self.preset])
        if self.preset == "paper":  # the original's per-task schedule (facts section 4)
            p = dataclasses.replace(p, **PAPER_TASK_OVERRIDES.get(self.task, {}))
            if self.method in PAPER_SIXTEEN_MINIBATCHES:
                p.num_mini_batches = 16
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
             render_workers: int = 0, action_ema: float = 1.0, backend: str = "cpu",
             device: str | None = None, dr: dict | None = None) -> VTDexEnv:
    task = make_task(task_name)
    tac = dict(tactile or {})
    if "hysteresis" in tac and tac["hysteresis"] is not None:
        tac["hysteresis"] = tuple(tac["hysteresis"])
    cfg = EnvConfig(num_envs=num_envs, split=split, seed=seed, nthread=nthread, tactile=TactileConfig(**tac),
                    objects=tuple(objects) if objects else None, camera=camera, image_size=image_size,
                    render_workers=render_workers, action_ema=action_ema, backend=backend, device=device)
    if dr is not None:
        from ..sim2real.randomization import RandomizedEnv

        return RandomizedEnv(task, cfg, dr)
    return VTDexEnv(task, cfg)


def build_run_env(config: "RunConfig", num_envs: int, seed: int, split: str = "seen", tactile: dict | None = None,
                  objects=None, dr: bool = True):
    """The env, the frozen-feature pipeline and the rsl_rl adapter of a run's method (`dr`: apply the run's
    domain randomization, if it has one)."""
    from ..models.encoders import FeaturePipeline

    method = get_method(config.method)
    size = config.resolved_image_size()
    env = make_env(config.task, num_envs, seed, split, config.nthread,
                   config.tactile if tactile is None else tactile, objects,
                   camera=config.camera if method.needs_images else None, image_size=size,
                   render_workers=config.render_workers, action_ema=config.action_ema,
                   backend=config.backend, device=config.device, dr=config.dr if dr else None)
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


def torch_threads_for(config: "RunConfig") -> int:
    """Torch intra-op threads of a run: `--torch-threads N`, else 1 for state / tactile methods (their small
    MLPs gain little from a second thread and lose most when another process shares the cores; see
    benchmarks/shared_cores.py) and all cores for image methods (encoders and ResNets do gain).
    0 (no change) under VTDEX_LEGACY_THREADS=1."""
    if config.torch_threads:
        return int(config.torch_threads)
    if os.environ.get("VTDEX_LEGACY_THREADS"):
        return 0
    return (os.cpu_count() or 1) if get_method(config.method).needs_images else 1


class Trainer:
    """One PPO run: environment, rsl_rl algorithm, logging and checkpoints."""

    def __init__(self, config: RunConfig, quiet: bool = False):
        self.config = config
        self.preset = config.resolved_preset()
        get_method(config.method)  # fail early on an unknown method
        threads = torch_threads_for(config)
        if threads:
            torch.set_num_threads(threads)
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
        self.saved_iteration: int | None = None  # the iteration of the last checkpoint written or loaded
        self._saved_at = time.time()
        self.interrupted: str | None = None  # "SIGINT" / "SIGTERM" when a signal stopped train()
        self._stop: str | None = None
        self._phase = "idle"

    # -- persistence ---------------------------------------------------------------------------------------
    def config_dict(self) -> dict:
        return {"run": dataclasses.asdict(self.config), "preset": dataclasses.asdict(self.preset),
                "task_config": dataclasses.asdict(self.env.task.config),
                "env": {"timestep": self.env.cfg.timestep, "substeps": self.env.cfg.substeps,
                        "objects": [o.name for o in self.env.objects]}}

    def save(self, keep: bool = True) -> str:
        """Write ``checkpoints/latest.pt`` and, with ``keep``, ``checkpoints/model_<it>.pt``; returns the path.

        The simulator's numpy state is stored as tensors (``safe_load.to_plain``), so the file loads
        with ``weights_only`` and no allow-list.
        """
        state = {
            "format": "vtdexmanip-ppo-1", "task": self.config.task, "method": self.config.method,
            "iteration": self.iteration, "alg": self.alg.save(), "torch_rng": torch.get_rng_state(),
            "env_state": to_plain(self.env.get_state()),
            "finished": {k: [float(x) for x in v] for k, v in self.vec.finished.items()},
            "hidden_dims": list(self.preset.hidden_dims),
        }
        latest = os.path.join(self.ckpt_dir, "latest.pt")
        path = os.path.join(self.ckpt_dir, f"model_{self.iteration}.pt") if keep else latest
        if keep:
            atomic_torch_save(state, path)
        atomic_torch_save(state, latest)
        self.saved_iteration, self._saved_at = self.iteration, time.time()
        return path

    def load(self, path: str) -> None:
        state = load_checkpoint(path)
        if state["task"] != self.config.task or state["method"] != self.config.method:
            raise ValueError(f"checkpoint {path} is for task {state['task']!r} / method {state['method']!r}, "
                             f"not {self.config.task!r} / {self.config.method!r}")
        if state.get("distill") is not None:
            raise ValueError(f"{path} belongs to a distilled student run: continue it with `vtdex distill --resume "
                             f"{self.run_dir}`")
        if state.get("policy_only"):
            raise ValueError(f"checkpoint {path} holds only a policy (for `vtdex eval` / `view`); it cannot be "
                             "resumed: resume from a full checkpoint (checkpoints/latest.pt of a training run)")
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
        self.saved_iteration = self.iteration
        self.trim_history()

    def trim_history(self) -> None:
        """Drop history rows beyond the current iteration: they belong to a run that did not get saved
        (a half-written last line of a killed run goes too)."""
        if not os.path.exists(self.history_path):
            return
        kept = []
        with open(self.history_path) as fh:
            for line in fh:
                try:
                    row = json.loads(line)
                except ValueError:
                    continue
                if row["iteration"] <= self.iteration:
                    kept.append(row)
        atomic_write_bytes(self.history_path, "".join(json.dumps(r) + "\n" for r in kept).encode())

    # -- the loop ------------------------------------------------------------------------------------------------
    def train(self, iterations: int | None = None) -> list[dict]:
        """Run PPO iterations up to ``iterations`` in total (default: the preset's); returns their rows.

        Checkpoints: every ``save_interval`` iterations and at the end (``model_<it>.pt`` + ``latest.pt``),
        at least every ``checkpoint_minutes`` and on SIGINT / SIGTERM (``latest.pt``). A signal lets the
        current iteration finish, saves and returns with ``self.interrupted`` set; a second SIGINT during
        collection stops at once (``KeyboardInterrupt``) after saving the policy of the last finished
        iteration. Progress: a rich bar on a terminal, else one plain line every ``LOG_EVERY`` iterations
        or ``LOG_SECONDS`` (nothing with ``quiet``).
        """
        from torch.utils.tensorboard import SummaryWriter

        total = self.preset.iterations if iterations is None else iterations
        if total < 0:
            raise ValueError(f"iterations must be >= 0, got {total}")
        atomic_write_json(os.path.join(self.run_dir, "config.json"), self.config_dict())
        writer = SummaryWriter(self.run_dir)
        rows = []
        plain = not self.quiet and not sys.stdout.isatty()
        progress = None if plain else _progress(self.quiet)
        task_id = progress.add_task(f"{self.config.task}/{self.config.method}", total=total,
                                    completed=self.iteration) if progress else None
        log = _PlainLog(self, total) if plain else None
        obs = self.vec.get_observations()
        self.alg.train_mode()
        steps_per_it = self.preset.num_steps_per_env * self.env.num_envs
        started = self._saved_at = time.time()
        self.interrupted = self._stop = None
        previous_handlers = self._install_signal_handlers()
        try:
            if progress:
                progress.start()
            while self.iteration < total and self._stop is None:
                t0 = time.time()
                sums: dict[str, float] = {}
                ep_success, ep_progress, ep_return = [], [], []
                self._phase = "collect"
                try:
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
                except KeyboardInterrupt:
                    # the policy and optimizer are those of the last finished iteration; the env is a few
                    # steps further (a valid state to continue from, not a bit-identical resume point)
                    self.interrupted = self._stop or "SIGINT"
                    if self.iteration > (self.saved_iteration or 0):
                        self.save(keep=False)
                    raise
                self._phase = "learn"
                t1 = time.time()
                losses, _stats = self.alg.update()  # rsl-rl-lib 6.x: (losses, statistics)
                t_learn = time.time() - t1
                self._phase = "log"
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
                    **(self.env.dr_log() if hasattr(self.env, "dr_log") else {}),
                }
                rows.append(row)
                for key, value in row.items():
                    if key != "iteration" and isinstance(value, (int, float)):
                        writer.add_scalar(_tb_name(key), value, self.iteration)
                with open(self.history_path, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
                now = time.time()
                out_of_time = (self.config.max_minutes is not None
                               and now - started > 60.0 * self.config.max_minutes)
                minutes = self.config.checkpoint_minutes
                overdue = bool(minutes) and now - self._saved_at >= 60.0 * minutes
                if self.iteration % self.preset.save_interval == 0 or self.iteration == total or out_of_time:
                    self.save()
                elif overdue or self._stop is not None:
                    self.save(keep=False)
                if progress:
                    progress.update(task_id, completed=self.iteration,
                                    description=_describe(self.config, row))
                if log:
                    log.row(row, last=self.iteration == total or out_of_time or self._stop is not None)
                if out_of_time:
                    break
            if self._stop is not None:
                self.interrupted = self._stop
                if self.iteration > (self.saved_iteration or 0):
                    self.save(keep=False)
        finally:
            self._phase = "idle"
            self._restore_signal_handlers(previous_handlers)
            if progress:
                progress.stop()
            writer.close()
        return rows

    # -- signals -------------------------------------------------------------------------------------------------
    def _install_signal_handlers(self) -> dict | None:
        """SIGINT / SIGTERM: finish the iteration, save, stop (only possible in the main thread)."""
        if threading.current_thread() is not threading.main_thread():
            return None
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                previous[sig] = signal.signal(sig, self._on_signal)
            except (ValueError, OSError):  # not settable here (e.g. an embedding interpreter)
                continue
        return previous

    def _restore_signal_handlers(self, previous: dict | None) -> None:
        for sig, handler in (previous or {}).items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)

    def _on_signal(self, signum, _frame) -> None:
        name = signal.Signals(signum).name
        if self._stop is None:
            self._stop = name
            print(f"vtdex train: {name}: finishing iteration {self.iteration + 1}, then saving a checkpoint and "
                  "stopping (Ctrl-C again stops during collection at once)", file=sys.stderr, flush=True)
        elif signum == signal.SIGINT and self._phase == "collect":
            raise KeyboardInterrupt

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


LOG_EVERY = 10
"""Without a terminal, print a summary line at least every this many iterations ..."""
LOG_SECONDS = 30.0
"""... or this many seconds, whichever comes first."""


class _PlainLog:
    """One flushed plain line per ``LOG_EVERY`` iterations or ``LOG_SECONDS`` (for log files and pipes)."""

    def __init__(self, trainer: "Trainer", total: int):
        self.trainer, self.total = trainer, total
        self.t = time.time()
        self.it = trainer.iteration
        self.first = True

    def row(self, row: dict, last: bool = False) -> None:
        now = time.time()
        it = row["iteration"]
        if not (self.first or last or it - self.it >= LOG_EVERY or now - self.t >= LOG_SECONDS):
            return
        steps = (it - self.it) * self.trainer.preset.num_steps_per_env * self.trainer.env.num_envs
        rate = steps / max(now - self.t, 1e-9)
        fmt = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
        cfg = self.trainer.config
        print(f"{cfg.task}/{cfg.method} iteration {it}/{self.total} | env steps {row['env_steps']} | "
              f"mean reward {row['mean_reward']:.4f} | success {fmt(row['success_rate'])} | "
              f"max progress {fmt(row['mean_progress_max'])} | {rate:.0f} steps/s", flush=True)
        self.t, self.it, self.first = now, it, False


def _checkpoint_hint(path: str) -> str:
    """How to fall back to an earlier checkpoint of the run that ``path`` belongs to."""
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.basename(folder) != "checkpoints":
        return "; it may be truncated — evaluate an earlier one with `vtdex eval RUN --checkpoint " \
               "RUN/checkpoints/model_<it>.pt`"
    run = os.path.dirname(os.path.dirname(path)) or "."
    kept = sorted((f for f in os.listdir(folder) if f.startswith("model_") and f.endswith(".pt")),
                  key=lambda f: int(f[6:-3]) if f[6:-3].isdigit() else -1)
    there = f" (there: {', '.join(kept[-3:])})" if kept else ""
    return (f"; it may be truncated — evaluate an earlier one with `vtdex eval {run} --checkpoint "
            f"{os.path.join(run, 'checkpoints', 'model_<it>.pt')}`{there}")


def load_checkpoint(path: str) -> dict:
    """Read a PPO checkpoint (a file, or a run folder: its ``checkpoints/latest.pt``) without running code.

    Raises ``FileNotFoundError`` when there is none, ``ValueError`` when it is unreadable (truncated),
    holds pickled code or objects (refused as unsafe, nothing of it runs) or is no PPO checkpoint.
    """
    if os.path.isdir(path):
        path = os.path.join(path, "checkpoints", "latest.pt") if os.path.isdir(os.path.join(path, "checkpoints")) \
            else os.path.join(path, "latest.pt")
    if not os.path.exists(path):
        raise FileNotFoundError(f"no checkpoint at {path}; train first with `vtdex train ... --out DIR`")
    state = safe_torch_load(path, "cpu", what="checkpoint", hint=_checkpoint_hint(path))
    if not isinstance(state, dict) or state.get("format") != "vtdexmanip-ppo-1":
        raise ValueError(f"{path} is not a vtdexmanip PPO checkpoint (missing format tag 'vtdexmanip-ppo-1')")
    state["env_state"] = from_plain(state.get("env_state"))  # numpy arrays were stored as tensors
    return state


def policy_only_checkpoint(src: str, dst: str) -> str:
    """Write the actor of checkpoint `src` alone to `dst` (what `vtdex eval` needs; no optimizer or sim state).

    A policy-only checkpoint evaluates and renders like the full one but cannot be resumed.
    """
    state = load_checkpoint(src)
    slim = {k: state[k] for k in ("format", "task", "method", "iteration", "hidden_dims") if k in state}
    slim["alg"] = {"actor_state_dict": state["alg"]["actor_state_dict"]}
    slim["policy_only"] = True
    os.makedirs(os.path.dirname(os.path.abspath(dst)), exist_ok=True)
    atomic_torch_save(slim, dst)
    return dst


def load_policy(alg, state: dict) -> None:
    """Load the actor (and, when present, the critic and optimizer) of a checkpoint into `alg`."""
    if state.get("policy_only"):
        alg.load(state["alg"], {"actor": True}, strict=True)
    else:
        alg.load(state["alg"], None, strict=True)


def run_config_from_dir(run_dir: str) -> RunConfig:
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} not found: {run_dir} is not a vtdexmanip run folder")
    with open(path) as fh:
        data = json.load(fh)
    cfg = RunConfig(**data["run"])
    cfg.out = run_dir
    return cfg


def _run_contents(run_dir: str) -> list[str]:
    """What makes ``run_dir`` a run folder that must not be overwritten (empty: it is not one)."""
    found = [name for name in ("config.json", "history.jsonl") if os.path.isfile(os.path.join(run_dir, name))]
    ckpt = os.path.join(run_dir, "checkpoints")
    if os.path.isdir(ckpt) and any(f.endswith(".pt") for f in os.listdir(ckpt)):
        found.append("checkpoints")
    return found


def _claim_run_dir(run_dir: str, overwrite: bool) -> str | None:
    """Refuse an existing run folder, or with ``overwrite`` move it to ``<run_dir>.old-<timestamp>``."""
    found = _run_contents(run_dir)
    if not found:
        return None
    if not overwrite:
        raise ValueError(f"{run_dir} already holds a run ({', '.join(found)}); continue it with "
                         f"`vtdex train --resume {run_dir}`, start over with --overwrite (the old folder is kept "
                         f"as {run_dir.rstrip(os.sep)}.old-<timestamp>) or choose another --out")
    base = f"{run_dir.rstrip(os.sep)}.old-{time.strftime('%Y%m%d-%H%M%S')}"
    dest, k = base, 1
    while os.path.exists(dest):
        dest, k = f"{base}-{k}", k + 1
    os.rename(run_dir, dest)
    print(f"vtdex train: moved the previous run {run_dir} to {dest}", file=sys.stderr, flush=True)
    return dest


RESUME_CHECKED = ("task", "method", "seed", "preset", "num_envs", "out")
"""Options that identify a run: given explicitly with ``resume`` they must agree with the saved config."""


def _check_resume_args(resume: str, saved: RunConfig, explicit: dict) -> None:
    conflicts = []
    for key, value in explicit.items():
        if key not in RESUME_CHECKED or value is None:
            continue
        if key == "out":
            if os.path.abspath(value) != os.path.abspath(resume):
                conflicts.append(f"--out {value} is not the resumed run folder {resume} (a resumed run stays "
                                 "in its folder)")
            continue
        have = saved.resolved_preset().num_envs if key == "num_envs" else getattr(saved, key)
        if value != have:
            conflicts.append(f"--{key.replace('_', '-')} {value} contradicts the run's {key} {have!r}")
    if conflicts:
        raise ValueError(f"cannot resume {resume} (see its config.json): " + "; ".join(conflicts)
                         + ". Leave these options out when resuming, or start a new run with another --out")


def train(config: RunConfig, resume: str | None = None, quiet: bool = False, *, overwrite: bool = False,
          explicit: dict | None = None) -> Trainer:
    """Train a new run, or continue the one in ``resume``.

    A new run refuses a folder that already holds one unless ``overwrite`` (the old folder is moved
    to ``<dir>.old-<timestamp>``). When resuming, ``explicit`` holds the options the user gave (see
    ``RESUME_CHECKED``); one that contradicts the saved run is an error. A run folder without a
    checkpoint yet (killed before its first one) starts again at iteration 0.
    """
    if resume and overwrite:
        raise ValueError("--overwrite starts a new run, --resume continues one: give only one of them")
    if resume:
        saved = run_config_from_dir(resume)
        _check_resume_args(resume, saved, dict(explicit or {}))
        if config.iterations is not None:
            saved.iterations = config.iterations
        saved.max_minutes = config.max_minutes
        saved.checkpoint_minutes = config.checkpoint_minutes
        config = saved
        check_file_hashes(config.object_files, f"cannot resume {resume}")
    else:
        get_method(config.method)  # an unknown method or task fails before any folder is touched
        from ..tasks.registry import get_task_class

        get_task_class(config.task)
        objects = resolve_object_specs(config.objects)  # absolute, so the run can resume from anywhere
        config = dataclasses.replace(config, objects=objects, object_files=file_hashes(objects))
        _claim_run_dir(config.run_dir(), overwrite)
    trainer = Trainer(config, quiet=quiet)
    if resume:
        ckpt_dir = os.path.join(resume, "checkpoints")
        if os.path.isdir(ckpt_dir) and any(f.endswith(".pt") for f in os.listdir(ckpt_dir)):
            trainer.load(resume)
        else:
            print(f"vtdex train: note: {resume} has no checkpoint yet (the run stopped before its first one); "
                  "starting it again at iteration 0", file=sys.stderr, flush=True)
            trainer.trim_history()
    trainer.train()
    return trainer
