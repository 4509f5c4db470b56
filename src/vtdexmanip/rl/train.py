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
import time

import numpy as np
import torch

from ..atomic import atomic_torch_save, atomic_write_bytes
from ..models.methods import get_method
from ..safe_load import to_plain
from ..sim.user_objects import check_file_hashes, file_hashes, resolve_object_specs
from .env_factory import build_run_env, rsl_train_cfg
from .run_dirs import atomic_write_json, claim_run_dir, start_run
# moved to their own modules; these names stay importable from here
from .checkpointing import (RunPolicy, load_checkpoint, load_policy, load_policy_into,  # noqa: F401
                            policy_only_checkpoint, prepare_torch)
from .run_config import (PAPER_SIXTEEN_MINIBATCHES, PAPER_TASK_OVERRIDES, PRESETS, PPOPreset,  # noqa: F401
                         RunConfig, run_config_from_dict, run_config_from_dir)
from .signals import announce_stop, install_stop_handlers, restore_handlers
from .train_log import (LOG_EVERY, LOG_SECONDS, PlainLog, describe_row, history_rows_until,  # noqa: F401
                        progress_bar, tb_name, write_history_row)


class Trainer:
    """One PPO run: environment, rsl_rl algorithm, logging and checkpoints."""

    def __init__(self, config: RunConfig, quiet: bool = False):
        self.config = config
        self.preset = config.resolved_preset()
        get_method(config.method)  # fail early on an unknown method
        self.run_dir, self.ckpt_dir = start_run(config)
        self.env, self.vec, (self.groups, self.critic_groups) = build_run_env(
            config, self.preset.num_envs, config.seed, "seen", objects=config.objects)
        from rsl_rl.algorithms import PPO

        self.train_cfg = rsl_train_cfg(self.preset, config.method, self.groups, self.critic_groups)
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # rsl_rl prints the models; keep stdout for results
            # the policy on the env's device: "cpu" in numpy mode, the Warp device in torch mode
            self.alg = PPO.construct_algorithm(self.vec.get_observations(), self.vec, self.train_cfg, self.vec.device)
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
        if self.vec.device.startswith("cuda"):  # torch mode on a GPU: the policy samples with the CUDA RNG
            state["cuda_rng"] = torch.cuda.get_rng_state(self.vec.device)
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
        if "cuda_rng" in state and self.vec.device.startswith("cuda"):
            torch.cuda.set_rng_state(state["cuda_rng"], self.vec.device)
        self.env.set_state(state["env_state"])
        self.vec.sync_observations()
        for key, values in state["finished"].items():
            self.vec.finished[key].clear()
            self.vec.finished[key].extend(values)
        self.saved_iteration = self.iteration
        self.trim_history()

    def init_from(self, source: str) -> dict:
        """Start this (new) run from the policy of `source`, a run folder or checkpoint of the same task, method
        and architecture: actor, critic and optimizer state from a full checkpoint (the actor alone from a
        policy-only one). The iteration count, RNG and environment stay this run's own. Returns
        ``{"run": source, "iteration": k}``."""
        state = load_checkpoint(source)
        if state["task"] != self.config.task or state["method"] != self.config.method:
            raise ValueError(f"--init-from {source} is a checkpoint of task {state['task']!r} / method "
                             f"{state['method']!r}; this run is {self.config.task!r} / {self.config.method!r}: "
                             "give the same --task and --method")
        if state.get("distill") is not None:
            raise ValueError(f"--init-from {source} is a distilled student; start from a PPO training run")
        try:
            load_policy_into(self.alg, state)
        except RuntimeError as err:
            raise ValueError(f"--init-from {source} does not fit this policy architecture (hidden dims "
                             f"{self.preset.hidden_dims}; same --preset, --actor-privileged and inputs as the "
                             f"source run?): {str(err).splitlines()[0]}") from err
        return {"run": source, "iteration": int(state["iteration"])}

    def trim_history(self) -> None:
        """Drop history rows beyond the current iteration: they belong to a run that did not get saved
        (a half-written last line of a killed run goes too)."""
        if not os.path.exists(self.history_path):
            return
        kept = history_rows_until(self.history_path, self.iteration)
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
        progress = None if plain else progress_bar(self.quiet)
        task_id = progress.add_task(f"{self.config.task}/{self.config.method}", total=total,
                                    completed=self.iteration) if progress else None
        log = PlainLog(self, total) if plain else None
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
                sums: dict = {}  # floats (numpy mode) or 0-d device tensors (torch mode), read once below
                episodes = 0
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
                                episodes += len(ep["success"])  # a shape, no device read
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
                fin = self.vec.finished  # torch mode: this iteration's finished episodes come to the host here
                sums = {k: float(v) for k, v in sums.items()}
                row = {
                    "iteration": self.iteration, "env_steps": self.iteration * steps_per_it,
                    "mean_reward": sum(sums.values()) / self.preset.num_steps_per_env,
                    "mean_return": float(np.mean(fin["return"])) if fin["return"] else None,
                    "success_rate": float(np.mean(fin["success"])) if fin["success"] else None,
                    "mean_progress_max": float(np.mean(fin["progress_max"])) if fin["progress_max"] else None,
                    "episodes_this_iteration": episodes,
                    "collect_s": t_collect, "learn_s": t_learn, "learning_rate": self.alg.learning_rate,
                    "action_std": float(self.alg.get_policy().output_std.detach().mean()),
                    "unstable_resets": self.env.unstable_resets,
                    **{f"loss/{k}": float(v) for k, v in losses.items()},
                    **{k.strip("/"): v / self.preset.num_steps_per_env for k, v in sums.items()},
                    **(self.env.dr_log() if hasattr(self.env, "dr_log") else {}),
                }
                rows.append(row)
                write_history_row(writer, self.history_path, row)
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
                                    description=describe_row(self.config, row))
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
        return install_stop_handlers(self._on_signal)

    def _restore_signal_handlers(self, previous: dict | None) -> None:
        restore_handlers(previous)

    def _on_signal(self, signum, _frame) -> None:
        if self._stop is None:
            self._stop = announce_stop("vtdex train", signum, self.iteration,
                                       " (Ctrl-C again stops during collection at once)")
        elif signum == signal.SIGINT and self._phase == "collect":
            raise KeyboardInterrupt

    def env_last_episode(self):
        return self.env.last_episode


RESUME_CHECKED = ("task", "method", "seed", "preset", "num_envs", "out", "array_backend", "objects", "tactile",
                  "camera", "image_size", "weights", "random_weights", "bf16", "asymmetric", "original_noise",
                  "privileged", "actor_privileged", "action_ema", "backend")
"""Options a run stores that define what it trains: given explicitly with ``resume`` they must agree with the
saved config (``tactile`` is a dict of the given `TactileConfig` fields)."""
RESUME_RUNTIME = ("iterations", "max_minutes", "checkpoint_minutes", "nthread", "torch_threads", "render_workers",
                  "device")
"""Options that only say how long, on how many threads or on which device the run goes on: given with
``resume`` they replace the saved values (``iterations``, ``max_minutes``, ``checkpoint_minutes`` always do)."""
RESUME_FLAGS = {"num_envs": "--num-envs", "array_backend": "--array-backend", "objects": "--object",
                "image_size": "--image-size", "random_weights": "--random-weights",
                "privileged": "--no-privileged", "actor_privileged": "--actor-privileged",
                "action_ema": "--action-ema"}
TACTILE_FLAGS = {"threshold": "--tac-threshold", "noise_std": "--tac-noise", "hysteresis": "--tac-hysteresis",
                 "mask": "--mask"}


def _same(given, have) -> bool:
    """Whether an option given on the command line equals the saved value (numbers within float rounding,
    sequences element-wise; a JSON list and a tuple alike)."""
    import math

    if isinstance(given, (list, tuple)) or isinstance(have, (list, tuple)):
        if given is None or have is None or len(given) != len(have):
            return given is None and have is None
        return all(_same(g, h) for g, h in zip(given, have))
    if isinstance(given, dict) or isinstance(have, dict):
        g, h = dict(given or {}), dict(have or {})
        return g.keys() == h.keys() and all(g[k] == h[k] or os.path.abspath(str(g[k])) == os.path.abspath(str(h[k]))
                                            for k in g)
    if isinstance(given, float) or isinstance(have, float):
        return given is not None and have is not None and math.isclose(float(given), float(have), rel_tol=1e-9)
    return given == have


def _shown(flag: str, value) -> str:
    if isinstance(value, bool):
        return flag
    if isinstance(value, (list, tuple)):
        return " ".join(f"{flag} {v}" for v in value) if flag == "--object" else f"{flag} {' '.join(map(str, value))}"
    if isinstance(value, dict):
        return " ".join(f"{flag} {k}={v}" for k, v in value.items())
    return f"{flag} {value}"


def _check_resume_args(resume: str, saved: RunConfig, explicit: dict) -> None:
    conflicts, tactile = [], False
    for key, value in explicit.items():
        if key not in RESUME_CHECKED or value is None:
            continue
        if key == "out":
            if os.path.abspath(value) != os.path.abspath(resume):
                conflicts.append(f"--out {value} is not the resumed run folder {resume} (a resumed run stays "
                                 "in its folder)")
            continue
        if key == "tactile":
            for name, v in value.items():
                have = getattr(saved.tactile, name)
                if not _same(v, have):
                    tactile = True
                    conflicts.append(f"{_shown(TACTILE_FLAGS[name], v)} contradicts the run's tactile {name} {have!r}")
            continue
        if key == "original_noise":  # the run's own None means the task's default: compare what it trained with
            if bool(value) != saved.noise_on():
                conflicts.append(f"--original-noise {'on' if value else 'off'} contradicts the run's original noise "
                                 f"({'on' if saved.noise_on() else 'off'})")
            continue
        have = saved.resolved_preset().num_envs if key == "num_envs" else getattr(saved, key)
        if key == "objects" and have is not None:
            have = tuple(have)
        if not _same(value, have):
            flag = RESUME_FLAGS.get(key, f"--{key.replace('_', '-')}")
            shown = _shown(flag, value)
            if key == "asymmetric":  # --asymmetric / --symmetric
                shown = "--asymmetric" if value else "--symmetric"
            elif key == "privileged":  # a flag that turns a default off
                shown = flag
            conflicts.append(f"{shown} contradicts the run's {key} {list(have) if isinstance(have, tuple) else have!r}")
    if conflicts:
        hint = (f" To measure the trained policy with other tactile settings, give them to `vtdex eval {resume}`."
                if tactile else "")
        raise ValueError(f"cannot resume {resume} (see its config.json): " + "; ".join(conflicts)
                         + ". Leave these options out when resuming (a resumed run keeps its own), or start a new "
                         "run with another --out." + hint)


def _missing_dirs(path: str) -> list[str]:
    """`path` and those of its parent folders that do not exist yet, deepest first."""
    missing, p = [], os.path.abspath(path)
    while not os.path.exists(p):
        missing.append(p)
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    return missing


def _remove_if_empty(folders: list[str]) -> bool:
    """Remove `folders` (deepest first) while they are empty; True if all of them are gone. A folder that holds
    anything stays, with its parents."""
    for folder in folders:
        try:
            os.rmdir(folder)
        except FileNotFoundError:
            continue
        except OSError:
            return False
    return True


def _check_user_objects(config: RunConfig) -> None:
    """Read and check every user object file of a new run (mesh, fragment, URDF, bottle), as its env will."""
    from ..sim.user_objects import is_user_object_spec
    from ..tasks.registry import make_task

    specs = [o for o in config.objects or () if is_user_object_spec(o)]
    if specs:
        task = make_task(config.task, overrides=config.task_set)
        for spec in specs:
            task.user_object(spec)


def train(config: RunConfig, resume: str | None = None, quiet: bool = False, *, overwrite: bool = False,
          explicit: dict | None = None) -> Trainer:
    """Train a new run, or continue the one in ``resume``.

    A new run refuses a folder that already holds one unless ``overwrite`` (the old folder is moved
    to ``<dir>.old-<timestamp>``). When resuming, ``explicit`` holds the options the user gave (see
    ``RESUME_CHECKED``); one that contradicts the saved run is an error, and those in ``RESUME_RUNTIME``
    replace the saved ones. A run folder without a checkpoint yet (killed before its first one) starts again
    at iteration 0. A run refused while its env is built (a user file that does not load, objects that
    cannot share an env, ...) leaves no folder it created behind, and a folder ``overwrite`` moved aside goes
    back to its place.
    """
    if resume and overwrite:
        raise ValueError("--overwrite starts a new run, --resume continues one: give only one of them")
    moved = None
    if resume:
        saved = run_config_from_dir(resume)
        explicit = dict(explicit or {})
        _check_resume_args(resume, saved, explicit)
        if config.iterations is not None:
            saved.iterations = config.iterations
        saved.max_minutes = config.max_minutes
        saved.checkpoint_minutes = config.checkpoint_minutes
        for key in RESUME_RUNTIME:  # threads, device: how the run goes on, not what it trains
            if explicit.get(key) is not None:
                setattr(saved, key, explicit[key])
        config = saved
        check_file_hashes(config.object_files, f"cannot resume {resume}")
    else:
        get_method(config.method)  # an unknown method or task fails before any folder is touched
        from ..tasks.registry import get_task_class

        get_task_class(config.task)
        objects = resolve_object_specs(config.objects)  # absolute, so the run can resume from anywhere
        config = dataclasses.replace(config, objects=objects, object_files=file_hashes(objects))
        if config.init_from:
            config.init_from = os.path.abspath(config.init_from)
            load_checkpoint(config.init_from)  # a missing or unreadable source fails before the folder is claimed
        _check_user_objects(config)  # a bad file fails before the folder is claimed
        moved = claim_run_dir(config.run_dir(), overwrite)
    run_dir = config.run_dir()
    created = _missing_dirs(os.path.join(run_dir, "checkpoints"))
    try:
        trainer = Trainer(config, quiet=quiet)
        loaded = False
        if resume:
            ckpt_dir = os.path.join(resume, "checkpoints")
            if os.path.isdir(ckpt_dir) and any(f.endswith(".pt") for f in os.listdir(ckpt_dir)):
                trainer.load(resume)
                loaded = True
            else:
                print(f"vtdex train: note: {resume} has no checkpoint yet (the run stopped before its first one); "
                      "starting it again at iteration 0", file=sys.stderr, flush=True)
                trainer.trim_history()
        if config.init_from and not loaded:  # a new run (or one that never saved): its start is the source's policy
            trainer.init_from(config.init_from)
    except BaseException:  # refused (objects that cannot share an env, a policy that does not fit, ...)
        if _remove_if_empty(created) and moved and not os.path.exists(run_dir):  # no folder left behind
            os.rename(moved, run_dir)  # --overwrite: the previous run goes back where it was
            print(f"vtdex train: moved the previous run back to {run_dir}", file=sys.stderr, flush=True)
        raise
    trainer.train()
    return trainer
