"""A run's configuration: PPO presets, `RunConfig` (what `config.json` stores under "run") and reading it back.

`run_config_from_dir` reads the ``config.json`` of any earlier run: options that a run folder lacks
take their defaults (older runs have no ``checkpoint_minutes`` or ``object_files``), the tactile
options become a `TactileConfig`, and keys this version does not know are dropped with a warning.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from dataclasses import dataclass, field

from ..models.methods import get_method
from ..tactile import TactileConfig


PROTOCOL = 2
"""The benchmark protocol new runs are trained under (``protocol`` in config.json; runs without it are 1):

* 1: the hand's mount follows each object (placement "object"), asymmetric critic, no observation / action
  noise, rsl_rl's exploration std;
* 2: the original's protocol: the task's mount (placement "task", tasks/common.py), the critic sees the
  actor's inputs, the original's observation / action noise in BottleCap and Table reorientation
  (`ORIGINAL_NOISE`), the original's exploration std and KL (`PPOPreset.exploration`).
`vtdex report` keeps runs of different protocols in different cells."""

ORIGINAL_NOISE_TASKS = ("bottle_cap", "table_reorient")
"""Tasks whose original turns on observation / action noise (`task.randomize`, facts section 2)."""

ORIGINAL_NOISE = {"proprio_noise": 0.002, "proprio_correlated": 0.001, "action_noise": 0.05,
                  "action_correlated": 0.015, "schedule_steps": 40000, "tactile_noise": 0.0,
                  "object_mass": None, "friction": None, "joint_damping": None, "actuator_gain": None}
"""The original's noise as a `tasks.randomization.DRConfig`: proprioception sigma 0.002 + correlated 0.001,
actions 0.05 + correlated 0.015, ramped over 40,000 steps; no tactile or physics randomization."""

PROTOCOL1_TASK_SET = {"bottle_cap": {"placement": "object"}, "lever": {"placement": "object"},
                      "faucet": {"placement": "object", "handle_damping": 0.5}}
"""The task config of protocol 1 runs where it differs from today's defaults: the mount that follows the object
(tasks/common.py `PLACEMENTS`), and the faucet hinge damping of that layout (docs/deviations.md 39)."""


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
    exploration: str = "original"
    """"original": the original's Gaussian, whose effective action std is sigma**2 (0.64 at init_std 0.8) while the
    KL of the adaptive learning rate is computed as if it were sigma (`rl.policy.OriginalGaussian`); "rsl":
    rsl_rl's Gaussian with std sigma and a consistent KL (runs before protocol 2)."""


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

PPO_SET_OWN_FLAGS = {"num_envs": "--num-envs", "iterations": "--iterations"}
"""Preset fields with their own `vtdex train` option: --ppo-set refuses them and names the option."""


SIGNED_PPO_FIELDS = frozenset({"entropy_coef"})
"""PPO preset fields that `--ppo-set` accepts below 0 (rsl_rl adds ``entropy_coef * -entropy`` to the loss)."""


def preset_with(preset: PPOPreset, overrides: dict) -> PPOPreset:
    """`preset` with `overrides` ({field: value}, values as strings or numbers: `vtdex train --ppo-set`) applied,
    each converted to the type of the field (``"1e-4"`` -> 1e-4 for learning_rate, ``"512,256"`` -> (512, 256)
    for hidden_dims). An unknown field, a field with its own option or a value that does not convert (or is not
    finite and positive where it must be) is a ValueError naming the fields. Only `entropy_coef` may be negative
    (`SIGNED_PPO_FIELDS`): that rewards a narrower action distribution, i.e. lowers the action std of a
    fine-tune."""
    import math

    fields = {f.name: getattr(preset, f.name) for f in dataclasses.fields(preset)}
    values = {}
    for key, value in overrides.items():
        if key in PPO_SET_OWN_FLAGS:
            raise ValueError(f"--ppo-set {key}: use {PPO_SET_OWN_FLAGS[key]} for it")
        if key not in fields:
            import difflib

            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            settable = [k for k in fields if k not in PPO_SET_OWN_FLAGS]
            raise ValueError(f"the PPO preset has no field {key!r}{hint}; its fields: {', '.join(settable)}")
        default = fields[key]
        try:
            if isinstance(default, tuple):
                parts = value if isinstance(value, (list, tuple)) else str(value).replace(",", " ").split()
                new = tuple(int(x) for x in parts)
                if not new or min(new) < 1:
                    raise ValueError
            elif isinstance(default, int):
                new = int(value)
                if new < 1:
                    raise ValueError
            else:
                new = float(value)
                if not math.isfinite(new) or (new < 0 and key not in SIGNED_PPO_FIELDS):
                    raise ValueError
        except (TypeError, ValueError):
            kind = ("positive integers separated by commas" if isinstance(default, tuple) else
                    "a positive integer" if isinstance(default, int) else
                    "a finite number" if key in SIGNED_PPO_FIELDS else "a finite number >= 0")
            raise ValueError(f"--ppo-set {key}={value!r}: expected {kind} (default {default!r})") from None
        values[key] = new
    return dataclasses.replace(preset, **values)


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
    tactile: TactileConfig = field(default_factory=TactileConfig)
    """The tactile signal model of the run's env (a dict from config.json is read into a TactileConfig)."""
    out: str | None = None
    max_minutes: float | None = None
    """Stop (with a checkpoint) once this much wall time has passed; resume continues."""
    checkpoint_minutes: float | None = 2.0
    """Rewrite checkpoints/latest.pt at least this often (wall time; None or 0: only every save_interval)."""
    privileged: bool = True
    """For tasks whose original actor saw privileged state (hand-over): keep feeding it."""
    actor_privileged: bool = False
    """The actor also sees the task's privileged state (object pose, joint angle, ...): for feasibility
    controllers and distillation teachers. Not a benchmark method: its results are not the paper's Base."""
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
    asymmetric: bool = False
    """The critic also sees the task's privileged state (the actor keeps the benchmark's inputs): for
    controllers, teachers and studies (`--asymmetric`); the benchmark's critic sees the actor's inputs."""
    original_noise: bool | None = None
    """The original's observation / action noise (`ORIGINAL_NOISE`) during training; None: on for the tasks
    whose original has it (`ORIGINAL_NOISE_TASKS`) under protocol 2, off otherwise."""
    protocol: int = PROTOCOL
    """The benchmark protocol of the run (`PROTOCOL`); read as 1 from runs that do not record it."""
    action_ema: float = 1.0
    """Joint-target smoothing factor (1 = off, the benchmark); see EnvConfig.action_ema."""
    backend: str = "cpu"
    """Physics back end: cpu (C MuJoCo) or warp (MuJoCo Warp); see EnvConfig.backend."""
    device: str | None = None
    """Warp device of the warp back end (cpu, cuda:0; None: Warp's default)."""
    array_backend: str = "numpy"
    """What the env's task code computes on (`EnvConfig.array_backend`): "numpy" (host arrays, the default) or
    "torch" (backend "warp" only: the env's observations, rewards and flags stay torch tensors on the Warp
    device and go to the policy, which then lives on that device, without host copies per step)."""
    task_set: dict = field(default_factory=dict)
    """Overrides of the task's config fields (`vtdex train --task-set KEY=VALUE`, e.g. spin_clip=2): for
    calibration studies; a run with any is not the benchmark's task. Stored in config.json; eval, view,
    export and distillation build the same task."""
    init_from: str | None = None
    """A run folder (or checkpoint file) whose policy, critic and optimizer state start this new run
    (`vtdex train --init-from`): fine-tuning, e.g. a feasibility specialist on a few objects. The run's own
    iterations count from 0; the source's task, method and architecture must match."""
    dr: dict | None = None
    """Domain randomization of the training env (`vtdex train --dr`): a `tasks.randomization.DRConfig`
    as a dict; None = off. Evaluation runs without it."""
    ppo_set: dict = field(default_factory=dict)
    """Overrides of the PPO preset's fields (`vtdex train --ppo-set KEY=VALUE`, e.g. desired_kl=0.008): for
    tuning studies and feasibility controllers; the task is unchanged. Stored in config.json (its "preset"
    part holds the values used)."""

    def __post_init__(self):
        self.tactile = TactileConfig.from_dict(self.tactile)
        if self.protocol not in (1, PROTOCOL):
            raise ValueError(f"protocol must be 1 or {PROTOCOL}, got {self.protocol!r}")
        if self.array_backend not in ("numpy", "torch"):
            raise ValueError(f"array_backend must be 'numpy' or 'torch', got {self.array_backend!r}")
        if self.array_backend == "torch" and self.backend != "warp":
            raise ValueError(f"array_backend 'torch' keeps the env's tensors on the warp back end's device; the "
                             f"run's backend is {self.backend!r}: use --backend warp --array-backend torch "
                             "(and --device cpu or cuda:0), or leave --array-backend at numpy")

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
        if self.protocol < 2:
            p.exploration = "rsl"
        return preset_with(p, self.ppo_set) if self.ppo_set else p

    def noise_on(self) -> bool:
        """Whether training adds the original's observation / action noise (`original_noise`)."""
        if self.original_noise is not None:
            return bool(self.original_noise)
        return self.protocol >= 2 and self.task in ORIGINAL_NOISE_TASKS

    def env_dr(self) -> dict | None:
        """The training env's randomization: the run's `dr`, else the original's noise when it is on."""
        if self.dr is not None:
            return self.dr
        # the randomizing env wraps the cpu back end only (docs/deviations.md 11)
        return dict(ORIGINAL_NOISE) if self.noise_on() and self.backend == "cpu" else None

    def task_overrides(self) -> dict:
        """The task config overrides the run's env is built with: `task_set`, on top of `PROTOCOL1_TASK_SET` for
        protocol 1 runs."""
        out = dict(self.task_set)
        if self.protocol < 2:
            out = {**PROTOCOL1_TASK_SET.get(self.task, {}), **out}
        return out

    def resolved_image_size(self) -> int:
        if self.image_size is not None:
            return self.image_size
        return 224 if self.preset == "paper" else 112

    def run_dir(self) -> str:
        method = self.method + ("_privileged" if self.actor_privileged else "")
        return self.out or os.path.join("runs", self.task, method, f"seed{self.seed}")


LEGACY_RUN_KEYS: dict[str, str] = {}
"""Old name -> current name of RunConfig options renamed since runs were first written (none yet)."""


def run_config_from_dict(data: dict) -> RunConfig:
    """A `RunConfig` from the "run" part of a ``config.json`` (old and new runs alike)."""
    data = {LEGACY_RUN_KEYS.get(k, k): v for k, v in data.items()}
    if "protocol" not in data:  # a run from before protocol 2: its defaults were those of protocol 1
        data = {"protocol": 1, "asymmetric": True, "original_noise": False, **data}
    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        warnings.warn(f"config.json: ignoring run option(s) {unknown} that this version does not know",
                      RuntimeWarning, stacklevel=2)
    return RunConfig(**{k: v for k, v in data.items() if k in known})


def run_config_from_dir(run_dir: str) -> RunConfig:
    """The `RunConfig` of the run in ``run_dir`` (its ``config.json``), with ``out`` set to ``run_dir``."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path} not found: {run_dir} is not a vtdexmanip run folder")
    with open(path) as fh:
        data = json.load(fh)
    cfg = run_config_from_dict(data["run"])
    cfg.out = run_dir
    return cfg
