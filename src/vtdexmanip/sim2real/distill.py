"""Teacher -> student distillation (DAgger) with `rsl_rl`'s `Distillation`: `vtdex distill`.

The teacher is a trained state / tactile run (ideally trained with `--dr`); the student is a vision or
visual-tactile method. The student acts (its Gaussian sample, ``student_std``) in the training env, the
teacher labels every visited state with its deterministic action, and the student regresses those
labels (mean squared error, `rsl_rl.algorithms.Distillation`), so its training states come from its own
behaviour (DAgger). The student sees augmented images (`models.augment`) and, by default, per-episode
random object colours; the env applies the teacher's domain randomization (or the defaults with
``dr=True``), so the teacher reads the inputs it was trained on.

A student run is an ordinary run folder: ``config.json`` (its ``run`` section is the student's
`RunConfig`, so `vtdex eval` and `vtdex export` work on it; its ``distill`` section records the teacher,
the options and the teacher's checkpoint hash), ``history.jsonl``, TensorBoard events and
``checkpoints/model_<it>.pt`` / ``latest.pt``, written atomically. A checkpoint holds the student as a
policy (what eval reads) and, under ``distill``, the student, teacher, optimizer, RNG, augmentation and
simulator state: ``vtdex distill --resume DIR`` continues bit-identically.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import os
import sys
import time
from dataclasses import dataclass

import numpy as np
import torch

from ..atomic import atomic_torch_save, atomic_write_bytes
from ..hashing import sha256_file
from ..models.augment import AugmentConfig, AugmentedPipeline, ImageAugment
from ..models.encoders import FeaturePipeline
from ..models.methods import get_method
from ..rl.adapter import RslRlVecEnv
from ..rl.checkpointing import load_checkpoint
from ..rl.env_factory import make_env, policy_groups, rsl_train_cfg
from ..rl.run_config import RunConfig, run_config_from_dir
from ..rl.run_dirs import atomic_write_json, claim_run_dir, start_run
from ..rl.signals import announce_stop, install_stop_handlers, restore_handlers
from ..rl.train_log import write_history_row
from ..safe_load import from_plain, to_plain
from ..tasks.randomization import DRConfig

FORMAT = "vtdexmanip-ppo-1"
"""Student checkpoints carry the PPO policy format (the student as ``actor_state_dict``) so eval reads them."""


@dataclass
class DistillConfig:
    teacher: str
    """The teacher's run folder."""
    iterations: int = 100
    num_steps_per_env: int = 16
    num_learning_epochs: int = 2
    gradient_length: int = 4
    learning_rate: float = 1e-3
    max_grad_norm: float | None = 1.0
    student_std: float = 0.1
    """Exploration noise of the acting student (its Gaussian's initial, untrained std)."""
    augment: dict | None = dataclasses.field(default_factory=dict)
    """`AugmentConfig` as a dict; None = no image augmentation."""
    object_colors: bool = True
    save_interval: int = 25
    max_minutes: float | None = None
    teacher_sha256: str = ""


def _teacher_checkpoint(teacher: str) -> str:
    path = os.path.join(teacher, "checkpoints", "latest.pt")
    if not os.path.isdir(teacher) or not os.path.exists(os.path.join(teacher, "config.json")):
        raise FileNotFoundError(f"teacher {teacher} is not a run folder (no config.json); give --teacher a folder "
                                "written by `vtdex train`")
    if not os.path.exists(path):
        raise FileNotFoundError(f"teacher {teacher} has no checkpoint ({path}); train it first with "
                                f"`vtdex train --resume {teacher}`")
    return path


def student_run_config(teacher_cfg: RunConfig, method: str, *, task: str | None = None, seed: int = 0,
                       num_envs: int = 16, iterations: int = 100, image_size: int = 64, camera: str | None = None,
                       out: str | None = None, dr: bool | None = None, object_colors: bool = True, nthread: int = 1,
                       torch_threads: int = 0, weights: dict | None = None, random_weights: bool = False,
                       bf16: bool = False) -> RunConfig:
    """The student's RunConfig from the teacher's: same task (and task overrides), tactile options, objects,
    action smoothing."""
    if task is not None and task != teacher_cfg.task:
        raise ValueError(f"the teacher {teacher_cfg.out} was trained on task {teacher_cfg.task!r}, not {task!r}: "
                         f"distil a {task} student from a {task} teacher (or leave --task out)")
    student, teacher = get_method(method), get_method(teacher_cfg.method)
    if teacher.needs_images:
        raise ValueError(f"the teacher {teacher_cfg.out} uses images (method {teacher.name!r}); a teacher must be a "
                         "state / tactile run (e.g. method t or base)")
    if not student.needs_images:
        raise ValueError(f"student method {student.name!r} sees no images; distil into a vision or visual-tactile "
                         "method (e.g. v_t, v, vt_resnet18, vt_joint_pretrain)")
    if dr is None:
        drd = dict(teacher_cfg.dr) if teacher_cfg.dr else None
    else:
        drd = DRConfig().to_dict() if dr else None
    if drd is None and object_colors:  # colours only: a randomizer with every other part off
        drd = DRConfig(proprio_noise=0, proprio_correlated=0, action_noise=0, action_correlated=0,
                       tactile_noise=0, object_mass=None, friction=None, joint_damping=None,
                       actuator_gain=None).to_dict()
    if drd is not None:
        drd["object_colors"] = bool(object_colors)
    return RunConfig(task=teacher_cfg.task, method=student.name, seed=seed, preset=teacher_cfg.preset,
                     num_envs=num_envs, iterations=iterations, nthread=nthread, torch_threads=torch_threads,
                     tactile=dict(teacher_cfg.tactile), out=out, privileged=teacher_cfg.privileged,
                     objects=teacher_cfg.objects, object_files=dict(teacher_cfg.object_files),
                     camera=camera or teacher_cfg.camera, image_size=image_size, render_workers=0,
                     weights=dict(weights or {}), random_weights=random_weights, bf16=bf16, asymmetric=False,
                     action_ema=teacher_cfg.action_ema, dr=drd, task_set=teacher_cfg.task_overrides())


class Distiller:
    def __init__(self, run: RunConfig, dcfg: DistillConfig, teacher_cfg: RunConfig, quiet: bool = False):
        from rsl_rl.algorithms import Distillation

        self.run, self.dcfg, self.teacher_cfg, self.quiet = run, dcfg, teacher_cfg, quiet
        self.run_dir, self.ckpt_dir = start_run(run)
        preset = run.resolved_preset()
        self.preset = preset
        self.env = make_env(run.task, preset.num_envs, run.seed, "seen", run.nthread, run.tactile, run.objects,
                            camera=run.camera, image_size=run.resolved_image_size(), render_workers=0,
                            action_ema=run.action_ema, dr=run.dr, task_set=run.task_overrides())
        inner = FeaturePipeline(get_method(run.method), run.resolved_image_size(), run.weights, run.random_weights,
                                run.bf16)
        self.augment = ImageAugment(AugmentConfig.from_dict(dcfg.augment), seed=run.seed) \
            if dcfg.augment is not None else None
        pipeline = AugmentedPipeline(self.augment, inner) if self.augment is not None else inner
        self.student_groups = policy_groups(run.method, type(self.env.task), run.privileged, run.actor_privileged)
        self.teacher_groups = policy_groups(teacher_cfg.method, type(self.env.task), teacher_cfg.privileged,
                                           teacher_cfg.actor_privileged)
        groups = list(dict.fromkeys(self.student_groups + self.teacher_groups))
        self.vec = RslRlVecEnv(self.env, groups=groups, pipeline=pipeline)
        s_cfg = rsl_train_cfg(preset, run.method, self.student_groups)["actor"]
        s_cfg["distribution_cfg"] = dict(s_cfg["distribution_cfg"], init_std=dcfg.student_std)
        t_cfg = rsl_train_cfg(teacher_cfg.resolved_preset(), teacher_cfg.method, self.teacher_groups)["actor"]
        self.train_cfg = {
            "num_steps_per_env": dcfg.num_steps_per_env,
            "obs_groups": {"student": self.student_groups, "teacher": self.teacher_groups},
            "student": s_cfg, "teacher": t_cfg,
            "algorithm": {"class_name": Distillation, "num_learning_epochs": dcfg.num_learning_epochs,
                          "gradient_length": dcfg.gradient_length, "learning_rate": dcfg.learning_rate,
                          "max_grad_norm": dcfg.max_grad_norm, "loss_type": "mse"},
            "multi_gpu": None,
        }
        import warnings

        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # rsl_rl prints the models
            self.alg = Distillation.construct_algorithm(self.vec.get_observations(), self.vec, self.train_cfg, "cpu")
        self.iteration = self.saved_iteration = 0
        self.interrupted: str | None = None  # "SIGINT" / "SIGTERM" when a signal stopped train()
        self._stop: str | None = None
        self.history_path = os.path.join(self.run_dir, "history.jsonl")

    def load_teacher(self, path: str) -> None:
        state = load_checkpoint(path)
        if state["task"] != self.run.task:
            raise ValueError(f"teacher checkpoint {path} is for task {state['task']!r}, the student's is "
                             f"{self.run.task!r}")
        try:
            self.alg.load(state["alg"], {"teacher": True}, strict=True)
        except RuntimeError as err:
            raise ValueError(f"teacher checkpoint {path} does not fit the teacher's architecture (method "
                             f"{self.teacher_cfg.method!r}, hidden dims {self.teacher_cfg.resolved_preset().hidden_dims}): "
                             f"{str(err).splitlines()[0]}") from err

    # -- files ----------------------------------------------------------------------------------------------
    def config_dict(self) -> dict:
        return {"run": dataclasses.asdict(self.run), "preset": dataclasses.asdict(self.preset),
                "task_config": dataclasses.asdict(self.env.task.config),
                "env": {"timestep": self.env.cfg.timestep, "substeps": self.env.cfg.substeps,
                        "objects": [o.name for o in self.env.objects]},
                "distill": dataclasses.asdict(self.dcfg),
                "teacher_run": dataclasses.asdict(self.teacher_cfg)}

    def save(self, keep: bool = True) -> str:
        student = self.alg.get_policy().state_dict()
        state = {
            "format": FORMAT, "task": self.run.task, "method": self.run.method, "iteration": self.iteration,
            "hidden_dims": list(self.preset.hidden_dims), "policy_only": True, "alg": {"actor_state_dict": student},
            "distill": {"alg": self.alg.save(), "torch_rng": torch.get_rng_state(),
                        "augment_rng": self.augment.get_state() if self.augment is not None else None,
                        "env_state": to_plain(self.env.get_state()),
                        "finished": {k: [float(x) for x in v] for k, v in self.vec.finished.items()},
                        # the policy's current observation as it was augmented (re-augmenting would differ)
                        "obs": {k: v.clone() for k, v in self.vec.get_observations().items()},
                        "teacher": self.dcfg.teacher},
        }
        latest = os.path.join(self.ckpt_dir, "latest.pt")
        path = os.path.join(self.ckpt_dir, f"model_{self.iteration}.pt") if keep else latest
        if keep:
            atomic_torch_save(state, path)
        atomic_torch_save(state, latest)
        self.saved_iteration = self.iteration
        return path

    def load(self, run_dir: str) -> None:
        state = load_checkpoint(run_dir)
        d = state.get("distill")
        if d is None:
            raise ValueError(f"{run_dir} holds no distillation state (a policy-only or PPO checkpoint); resume "
                             "PPO runs with `vtdex train --resume`")
        self.alg.load(d["alg"], {"student": True, "teacher": True, "optimizer": True}, strict=True)
        self.iteration = self.saved_iteration = int(state["iteration"])
        torch.set_rng_state(d["torch_rng"])
        if self.augment is not None and d.get("augment_rng") is not None:
            self.augment.set_state(d["augment_rng"])
        self.env.set_state(from_plain(d["env_state"]))
        from tensordict import TensorDict

        if d.get("obs") is not None:
            self.vec._obs = TensorDict(dict(d["obs"]), batch_size=[self.env.num_envs])
        else:  # a checkpoint without the augmented observation: augment it again (not bit-identical)
            self.vec._obs = self.vec._to_td(self.env._obs)
        for key, values in d["finished"].items():
            self.vec.finished[key].clear()
            self.vec.finished[key].extend(values)
        if os.path.exists(self.history_path):  # drop rows of iterations that were never saved
            with open(self.history_path) as fh:
                rows = [r for r in (json.loads(x) for x in fh if x.strip()) if r["iteration"] <= self.iteration]
            atomic_write_bytes(self.history_path, "".join(json.dumps(r) + "\n" for r in rows).encode())

    # -- loop -------------------------------------------------------------------------------------------------
    def train(self) -> list[dict]:
        from torch.utils.tensorboard import SummaryWriter

        total = self.dcfg.iterations
        atomic_write_json(os.path.join(self.run_dir, "config.json"), self.config_dict())
        writer = SummaryWriter(self.run_dir)
        obs = self.vec.get_observations()
        self.alg.train_mode()
        steps_per_it = self.dcfg.num_steps_per_env * self.env.num_envs
        started = last_print = time.time()
        rows = []
        self.interrupted = self._stop = None
        previous_handlers = install_stop_handlers(self._on_signal)
        try:
            while self.iteration < total and self._stop is None:
                t0 = time.time()
                gap = []
                with torch.inference_mode():
                    for _ in range(self.dcfg.num_steps_per_env):
                        actions = self.alg.act(obs)
                        teacher = self.alg.transition.privileged_actions
                        gap.append(float((self.alg.student.output_mean - teacher).pow(2).mean()))
                        obs, rewards, dones, extras = self.vec.step(actions)
                        self.alg.process_env_step(obs, rewards, dones, extras)
                t_collect = time.time() - t0
                t1 = time.time()
                losses, _ = self.alg.update()
                t_learn = time.time() - t1
                self.iteration += 1
                fin = self.vec.finished
                row = {"iteration": self.iteration, "env_steps": self.iteration * steps_per_it,
                       "success_rate": float(np.mean(fin["success"])) if fin["success"] else None,
                       "mean_return": float(np.mean(fin["return"])) if fin["return"] else None,
                       "mean_progress_max": float(np.mean(fin["progress_max"])) if fin["progress_max"] else None,
                       "action_mse_to_teacher": float(np.mean(gap)), "collect_s": t_collect, "learn_s": t_learn,
                       **{f"loss/{k}": float(v) for k, v in losses.items()},
                       **(self.env.dr_log() if hasattr(self.env, "dr_log") else {})}
                rows.append(row)
                write_history_row(writer, self.history_path, row)
                out_of_time = self.dcfg.max_minutes is not None and time.time() - started > 60 * self.dcfg.max_minutes
                if self.iteration % self.dcfg.save_interval == 0 or self.iteration == total or out_of_time:
                    self.save()
                if not self.quiet and (time.time() - last_print > 30 or self.iteration in (1, total) or out_of_time):
                    last_print = time.time()
                    sr = row["success_rate"]
                    print(f"distill {self.run.task}/{self.run.method} iteration {self.iteration}/{total} | env steps "
                          f"{row['env_steps']} | behaviour loss {row['loss/behavior']:.4f} | student success "
                          f"{'-' if sr is None else f'{sr:.2f}'} | {steps_per_it / (time.time() - t0):.0f} steps/s",
                          flush=True)
                if out_of_time:
                    break
            if self._stop is not None:
                self.interrupted = self._stop
                if self.iteration > self.saved_iteration:
                    self.save(keep=False)
        finally:
            restore_handlers(previous_handlers)
            writer.close()
        return rows

    def _on_signal(self, signum, _frame) -> None:
        if self._stop is None:
            self._stop = announce_stop("vtdex distill", signum, self.iteration)


def distill(teacher: str | None, method: str | None, *, out: str | None = None, resume: str | None = None,
            overwrite: bool = False, quiet: bool = False, iterations: int | None = None,
            max_minutes: float | None = None, task: str | None = None, seed: int = 0, num_envs: int = 16,
            image_size: int = 64, camera: str | None = None, dr: bool | None = None, object_colors: bool = True,
            augment: bool = True, nthread: int = 1, torch_threads: int = 0, weights: dict | None = None,
            random_weights: bool = False, bf16: bool = False, **options) -> Distiller:
    """Start a distillation (``teacher`` + student ``method``) or continue one (``resume``)."""
    if resume:
        path = os.path.join(resume, "config.json")
        if not os.path.exists(path):
            raise FileNotFoundError(f"{path} not found: {resume} is not a student run folder")
        with open(path) as fh:
            data = json.load(fh)
        if "distill" not in data:
            raise ValueError(f"{resume} is a PPO run, not a distillation; continue it with `vtdex train --resume`")
        run = run_config_from_dir(resume)
        dcfg = DistillConfig(**data["distill"])
        if teacher and os.path.abspath(teacher) != os.path.abspath(dcfg.teacher):
            raise ValueError(f"{resume} was distilled from {dcfg.teacher}, not {teacher}: leave --teacher out when "
                             "resuming")
        if iterations is not None:
            dcfg.iterations = iterations
        dcfg.max_minutes = max_minutes
        teacher_cfg = RunConfig(**data["teacher_run"])
        d = Distiller(run, dcfg, teacher_cfg, quiet=quiet)
        if os.path.exists(os.path.join(resume, "checkpoints", "latest.pt")):
            d.load(resume)
        else:
            d.load_teacher(_teacher_checkpoint(dcfg.teacher))
        d.train()
        return d
    if not teacher or not method:
        raise ValueError("vtdex distill needs --teacher RUN_DIR and --method STUDENT_METHOD (or --resume DIR)")
    ckpt = _teacher_checkpoint(teacher)
    teacher_cfg = run_config_from_dir(teacher)
    run = student_run_config(teacher_cfg, method, task=task, seed=seed, num_envs=num_envs,
                             iterations=iterations or DistillConfig.iterations, image_size=image_size, camera=camera,
                             out=out, dr=dr, object_colors=object_colors, nthread=nthread,
                             torch_threads=torch_threads, weights=weights, random_weights=random_weights, bf16=bf16)
    if run.out is None:
        run.out = os.path.join("runs", run.task, f"{run.method}_distilled", f"seed{seed}")
    dcfg = DistillConfig(teacher=os.path.abspath(teacher), iterations=iterations or DistillConfig.iterations,
                         augment={} if augment else None, object_colors=object_colors, max_minutes=max_minutes,
                         teacher_sha256=sha256_file(ckpt), **options)
    if teacher_cfg.dr is None and not quiet:
        print(f"vtdex distill: note: the teacher {teacher} was trained without domain randomization (--dr)",
              file=sys.stderr)
    claim_run_dir(run.run_dir(), overwrite)
    d = Distiller(run, dcfg, teacher_cfg, quiet=quiet)
    d.load_teacher(ckpt)
    d.train()
    return d
