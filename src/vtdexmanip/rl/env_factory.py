"""The env of a run and its observation groups, built in one place below the trainer.

`make_env` builds a task's batched env (domain-randomized when asked); `build_run_env` adds a run's
frozen-feature pipeline and the rsl_rl adapter; `policy_groups` / `critic_groups` choose the observation
groups of actor and critic; `rsl_train_cfg` is the rsl_rl configuration of a preset; `torch_threads_for`
the torch threads of a run. Training, evaluation, distillation, export and the app layer all build their
envs through here.
"""

from __future__ import annotations

import os

from ..models.methods import get_method
from ..tactile import TactileConfig
from ..tasks.base import EnvConfig, VTDexEnv
from ..tasks.randomization import RandomizedEnv
from ..tasks.registry import make_task
from .adapter import RslRlVecEnv
from .run_config import PPOPreset, RunConfig


def make_env(task_name: str, num_envs: int, seed: int, split: str = "seen", nthread: int = 0,
             tactile: TactileConfig | dict | None = None, objects=None, camera: str | None = None,
             image_size: int = 224, render_workers: int = 0, action_ema: float = 1.0, backend: str = "cpu",
             device: str | None = None, dr: dict | None = None, task_set: dict | None = None,
             array_backend: str = "numpy") -> VTDexEnv:
    """A task's env; `tactile` is a `TactileConfig` (a dict of its fields is accepted too); `dr`: a
    `tasks.randomization.DRConfig` dict for a domain-randomized env; `task_set`: overrides of the
    task's config fields (`tasks.registry.task_config_with`)."""
    task = make_task(task_name, overrides=task_set)
    cfg = EnvConfig(num_envs=num_envs, split=split, seed=seed, nthread=nthread,
                    tactile=TactileConfig.from_dict(tactile), objects=tuple(objects) if objects else None,
                    camera=camera, image_size=image_size, render_workers=render_workers, action_ema=action_ema,
                    backend=backend, device=device, array_backend=array_backend)
    if dr is not None:
        return RandomizedEnv(task, cfg, dr)
    return VTDexEnv(task, cfg)


def build_run_env(config: "RunConfig", num_envs: int, seed: int, split: str = "seen",
                  tactile: TactileConfig | dict | None = None, objects=None, pipeline=None, dr: bool = True):
    """The env, the frozen-feature pipeline and the rsl_rl adapter of a run's method.

    `tactile` replaces the run's tactile options; `pipeline` reuses the frozen encoders (`vec.pipeline`)
    of an earlier call for the same run instead of building (and loading) them again; `dr`: apply the
    run's domain randomization, if it has one.
    """
    from ..models.encoders import FeaturePipeline

    method = get_method(config.method)
    size = config.resolved_image_size()
    env = make_env(config.task, num_envs, seed, split, config.nthread,
                   config.tactile if tactile is None else tactile, objects,
                   camera=config.camera if method.needs_images else None, image_size=size,
                   render_workers=config.render_workers, action_ema=config.action_ema,
                   backend=config.backend, device=config.device, dr=config.env_dr() if dr else None,
                   task_set=config.task_overrides(), array_backend=config.array_backend)
    if pipeline is None:
        pipeline = FeaturePipeline(method, size, config.weights, config.random_weights, config.bf16)
    groups = policy_groups(config.method, type(env.task), config.privileged, config.actor_privileged)
    critic = critic_groups(groups, config.asymmetric)
    vec_groups = list(dict.fromkeys(groups + critic))
    return env, RslRlVecEnv(env, groups=vec_groups, pipeline=pipeline), (groups, critic)


def policy_groups(method_name: str, task_cls, privileged: bool = True, actor_privileged: bool = False) -> list[str]:
    """The actor's observation groups: the method's, plus the task's privileged state where the original
    actor saw it (hand-over, unless ``privileged`` is False) or where the run asks for a privileged-state
    actor (``actor_privileged``: feasibility and teacher policies, not a benchmark method)."""
    groups = list(get_method(method_name).obs_groups)
    if actor_privileged or (privileged and getattr(task_cls, "actor_privileged", False)):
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

    from .policy import FusionModel, distribution_class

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
        "actor": {**common, "distribution_cfg": {"class_name": distribution_class(preset.exploration),
                                                 "init_std": preset.init_std,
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
