"""The `vtdex` command line: tasks, methods, train, eval, view."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys

from .tactile import TactileConfig


def _tactile_args(p: argparse.ArgumentParser, *, override: bool = False) -> None:
    """The tactile options, declared once: `train` (unset ones take `TactileConfig`'s defaults) and `eval`
    (``override``: unset ones keep the run's)."""
    d = TactileConfig()
    default = (lambda _v: "the run's") if override else (lambda v: v)
    p.add_argument("--tac-threshold", type=float, default=None,
                   help=f"pad force threshold in N (default {default(d.threshold)})")
    p.add_argument("--tac-noise", type=float, default=None,
                   help=f"Gaussian noise sigma on pad forces, N (default {default(d.noise_std)})")
    p.add_argument("--tac-hysteresis", type=float, nargs=2, metavar=("LOW", "HIGH"), default=None,
                   help="hysteresis thresholds in N (replaces --tac-threshold)")
    p.add_argument("--mask", choices=["vis", "tac"], default=None,
                   help="zero one modality" + (" at deployment" if override else ""))


def _tactile_given(args) -> dict:
    """The tactile options given on the command line, as `TactileConfig` fields."""
    given = {"threshold": args.tac_threshold, "noise_std": args.tac_noise,
             "hysteresis": tuple(args.tac_hysteresis) if args.tac_hysteresis else None, "mask": args.mask}
    return {k: v for k, v in given.items() if v is not None}


def _tactile_config(args, base: TactileConfig | None = None) -> TactileConfig:
    """`base` (default: `TactileConfig()`) with the tactile options given on the command line."""
    return dataclasses.replace(base or TactileConfig(), **_tactile_given(args))


def _add_backend_args(p, default: str | None = "cpu", array_backend: bool = False) -> None:
    """--backend / --device (/ --array-backend); argparse leaves them None when not given (`default` is what the
    help names: train's default, or None for "the run's")."""
    p.add_argument("--backend", choices=["cpu", "warp"], default=None,
                   help="physics: cpu (C MuJoCo, default) or warp (MuJoCo Warp)" if default else
                   "physics back end (default: the run's)")
    p.add_argument("--device", default=None, help="Warp device of --backend warp: cpu, cuda, cuda:0 (default: Warp's)")
    if array_backend:
        p.add_argument("--array-backend", choices=["numpy", "torch"], default=None,
                       help="torch (with --backend warp): the env's observations, rewards and flags stay torch "
                            "tensors on the Warp device, and the policy runs there (default numpy" +
                            (")" if default else "; eval: the run's)"))


def cmd_tasks(args) -> int:
    from .tasks.registry import task_table

    rows = task_table()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title="vtdexmanip tasks")
    for col in ("task", "gym id", "title", "episode", "actions", "seen", "unseen"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["task"], r["gym_id"], r["title"], str(r["episode_length"]), str(r["action_dim"]),
                      str(len(r["seen"])), str(len(r["unseen"])))
    Console().print(table)
    return 0


def cmd_methods(args) -> int:
    from .models.encoders import method_table

    rows = method_table()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"vtdexmanip methods ({len(rows)})")
    for col in ("method", "paper name", "modalities", "vision", "tactile", "pretrained", "joint", "frozen",
                "latent", "weights"):
        table.add_column(col)
    for r in rows:
        table.add_row(r["method"], r["display"], "+".join(r["modalities"]), str(r["vision_encoder"] or "-"),
                      str(r["tactile_encoder"] or "-"), "yes" if r["pretrained"] else "no",
                      "yes" if r["joint_pretraining"] else "no", "yes" if r["frozen"] else "no",
                      str(r["feature_dim"] or "raw"), r["weights"])
    Console(width=160).print(table)
    return 0


def _weights_dict(items) -> dict:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"--weights expects NAME=PATH (e.g. vt_mae=runs/pretrain/encoder.pt), got {item!r}")
        name, path = item.split("=", 1)
        out[name.strip()] = path.strip()
    return out


TRAIN_DEFAULTS = {"task": "bottle_cap", "method": "base", "seed": 0, "preset": "quick"}
"""Defaults of the options that identify a run (argparse leaves them None, so that what the user gave
explicitly is known and checked against the saved run when resuming)."""


def cmd_train(args) -> int:
    import signal

    from .rl.train import RunConfig, train

    if args.iterations is not None and args.iterations < 0:
        raise ValueError(f"--iterations must be >= 0, got {args.iterations}")
    if args.num_envs is not None and args.num_envs < 1:
        raise ValueError(f"--num-envs must be >= 1, got {args.num_envs}")
    if args.checkpoint_minutes is not None and args.checkpoint_minutes < 0:
        raise ValueError(f"--checkpoint-minutes must be >= 0 (0: only every save_interval), got {args.checkpoint_minutes}")
    if args.resume and args.task_set:
        raise ValueError(f"--task-set cannot change a resumed run: {args.resume} keeps the task overrides of its "
                         "config.json ('task_set'); start a new run to change them")
    if args.resume and args.ppo_set:
        raise ValueError(f"--ppo-set cannot change a resumed run: {args.resume} keeps the PPO settings of its "
                         "config.json ('ppo_set'); start a new run (e.g. --init-from it) to change them")
    if args.resume and args.init_from:
        raise ValueError(f"--init-from starts a new run from another run's policy; {args.resume} is resumed from its "
                         "own checkpoint: give one of --resume and --init-from")
    if args.resume and (args.dr or args.dr_set):
        raise ValueError(f"--dr / --dr-set cannot change a resumed run: {args.resume} keeps the domain randomization "
                         "of its config.json ('dr'); start a new run to change it")
    if args.resume and args.object_scale is not None and not args.object:
        from .rl.run_config import run_config_from_dir

        objects = run_config_from_dir(args.resume).objects
        raise ValueError(f"--object-scale cannot change a resumed run: {args.resume} keeps the objects of its "
                         f"config.json ({', '.join(objects) if objects else 'the seen split'}); leave --object-scale "
                         "out when resuming, or start a new run with --object PATH --object-scale S")
    objects = _train_objects(args)
    explicit = {k: getattr(args, k) for k in ("task", "method", "seed", "preset", "num_envs", "out", "array_backend")
                if getattr(args, k) is not None}
    if args.resume:  # every other option the run stores, where given: checked against it (or, run-time ones, used)
        from .sim.user_objects import resolve_object_specs

        given = {"objects": resolve_object_specs(objects) if objects else None,
                 "tactile": _tactile_given(args) or None, "camera": args.camera, "image_size": args.image_size,
                 "weights": _weights_dict(args.weights) or None, "random_weights": args.random_weights or None,
                 "bf16": args.bf16 or None,
                 "asymmetric": _asymmetric(args) if args.asymmetric or args.symmetric else None,
                 "original_noise": None if args.original_noise is None else args.original_noise == "on",
                 "privileged": False if args.no_privileged else None,
                 "actor_privileged": args.actor_privileged or None, "action_ema": args.action_ema,
                 "backend": args.backend, "nthread": args.threads, "torch_threads": args.torch_threads,
                 "render_workers": args.render_workers, "device": args.device}
        explicit.update({k: v for k, v in given.items() if v is not None})
    ident = {k: explicit.get(k, default) for k, default in TRAIN_DEFAULTS.items()}
    cfg = RunConfig(**ident, num_envs=args.num_envs,
                    iterations=args.iterations, nthread=args.threads or 0, tactile=_tactile_config(args),
                    out=args.out, max_minutes=args.max_minutes, privileged=not args.no_privileged,
                    actor_privileged=args.actor_privileged, task_set=_task_set(args), ppo_set=_ppo_set(args),
                    objects=objects, camera=args.camera or "ego",
                    image_size=args.image_size, render_workers=args.render_workers or 0,
                    weights=_weights_dict(args.weights), random_weights=args.random_weights, bf16=args.bf16,
                    torch_threads=args.torch_threads or 0, action_ema=1.0 if args.action_ema is None else args.action_ema,
                    asymmetric=_asymmetric(args),
                    original_noise=None if args.original_noise is None else args.original_noise == "on",
                    backend=args.backend or "cpu", device=args.device, dr=_dr_dict(args),
                    array_backend=args.array_backend or "numpy", init_from=args.init_from,
                    checkpoint_minutes=2.0 if args.checkpoint_minutes is None else args.checkpoint_minutes)
    run = args.resume or cfg.run_dir()
    try:
        trainer = train(cfg, resume=args.resume, quiet=args.quiet, overwrite=args.overwrite, explicit=explicit)
    except KeyboardInterrupt:
        print(f"vtdex train: interrupted; the last finished iteration is saved. Continue with "
              f"`vtdex train --resume {run}`", file=sys.stderr)
        return 130
    if os.path.exists(trainer.history_path):
        _print_curve_summary(trainer.history_path)
    else:
        print(f"0 iterations: wrote {os.path.join(trainer.run_dir, 'config.json')}, nothing trained "
              f"(train it with `vtdex train --resume {trainer.run_dir} --iterations N`)")
    print(f"run folder: {trainer.run_dir}")
    if trainer.interrupted:
        print(f"vtdex train: stopped by {trainer.interrupted} at iteration {trainer.iteration} (checkpoint saved); "
              f"continue with `vtdex train --resume {trainer.run_dir}`", file=sys.stderr)
        return 128 + int(getattr(signal, trainer.interrupted))
    return 0


def _key_values(items, flag: str, example: str) -> dict:
    """Repeated `flag KEY=VALUE` options as {KEY: VALUE} (strings, stripped)."""
    values = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"{flag} expects KEY=VALUE (e.g. {example}), got {item!r}")
        key, value = (x.strip() for x in item.split("=", 1))
        values[key] = value
    return values


def _asymmetric(args) -> bool:
    if args.asymmetric and args.symmetric:
        raise ValueError("--asymmetric and --symmetric contradict each other: give one (the default is symmetric)")
    return bool(args.asymmetric)


def _task_set(args) -> dict:
    """--task-set KEY=VALUE ... as a dict, checked against the task's config fields before anything runs."""
    from .tasks.registry import task_config_with

    values = _key_values(args.task_set, "--task-set", "spin_clip=2")
    if values:
        task_config_with(args.task or TRAIN_DEFAULTS["task"], values)  # names the task's fields on a typo
    return values


def _ppo_set(args) -> dict:
    """--ppo-set KEY=VALUE ... as a dict, checked against the PPO preset's fields before anything runs."""
    from .rl.run_config import PRESETS, preset_with

    values = _key_values(args.ppo_set, "--ppo-set", "desired_kl=0.008")
    if values:
        preset_with(PRESETS[args.preset or TRAIN_DEFAULTS["preset"]], values)
    return values


def _dr_dict(args) -> dict | None:
    """--dr [--dr-set KEY=VALUE ...] as a DRConfig dict (validated), or None."""
    if not args.dr:
        if args.dr_set:
            raise ValueError("--dr-set changes domain randomization: give --dr as well")
        return None
    from .tasks.randomization import DRConfig

    values = {}
    for item in args.dr_set or []:
        if "=" not in item:
            raise ValueError(f"--dr-set expects KEY=VALUE (e.g. object_mass=0.5,1.5 or action_noise=0.05), got {item!r}")
        key, value = (x.strip() for x in item.split("=", 1))
        if value.lower() in ("none", "off"):
            values[key] = None
        elif value.lower() in ("true", "false"):
            values[key] = value.lower() == "true"
        elif "," in value:
            values[key] = [float(x) for x in value.split(",")]
        else:
            values[key] = float(value) if key != "schedule_steps" else int(value)
    return DRConfig.from_dict(values).to_dict()


def _print_curve_summary(history_path: str) -> None:
    with open(history_path) as fh:
        rows = [json.loads(line) for line in fh if line.strip()]
    if not rows:
        return
    picks = sorted({0, len(rows) // 4, len(rows) // 2, 3 * len(rows) // 4, len(rows) - 1})
    print("learning curve (iteration: mean step reward | mean return | success | mean max progress)")
    for i in picks:
        r = rows[i]
        fmt = lambda v, f: "   -  " if v is None else format(v, f)  # noqa: E731
        print(f"  {r['iteration']:6d}: {r['mean_reward']:7.3f} | {fmt(r['mean_return'], '8.1f')} | "
              f"{fmt(r['success_rate'], '5.2f')} | {fmt(r['mean_progress_max'], '6.2f')}")


def _train_objects(args) -> tuple[str, ...] | None:
    """--object values, user files given --object-scale unless they carry their own @SCALE."""
    if args.object_scale is not None:
        from .sim.user_objects import is_user_object_spec, with_scale

        if not (args.object_scale > 0):
            raise ValueError(f"--object-scale must be a positive number, got {args.object_scale}")
        if not any(is_user_object_spec(o) for o in args.object or ()):
            raise ValueError("--object-scale scales user object files: give one with --object PATH")
        return tuple(with_scale(o, args.object_scale) for o in args.object)
    return tuple(args.object) if args.object else None


def cmd_eval(args) -> int:
    from .rl.evaluate import evaluate

    overrides = None  # None: the run's own tactile options, and the result goes to eval.json
    if _tactile_given(args):
        from .rl.run_config import run_config_from_dir

        overrides = _tactile_config(args, run_config_from_dir(args.run_dir).tactile)
    if args.num_envs is not None and args.num_envs < 1:
        raise ValueError(f"--num-envs must be >= 1, got {args.num_envs}")
    if args.threads is not None and args.threads < 0:
        raise ValueError(f"--threads must be >= 0 (0 = all cores), got {args.threads}")
    result = evaluate(args.run_dir, split=args.split, episodes=args.episodes, num_envs=args.num_envs,
                      seed=args.seed, tactile=overrides, checkpoint=args.checkpoint, objects=args.object,
                      backend=args.backend, device=args.device, stochastic=args.stochastic,
                      array_backend=args.array_backend, nthread=args.threads, out=args.out)
    sampled = None
    if not args.stochastic and not args.mean_only:  # sampled actions beside the mean action, as training sees them
        sampled = evaluate(args.run_dir, split=args.split, episodes=args.episodes, num_envs=args.num_envs,
                           seed=args.seed, tactile=overrides, checkpoint=args.checkpoint, objects=args.object,
                           backend=args.backend, device=args.device, stochastic=True,
                           array_backend=args.array_backend, nthread=args.threads, out=args.out)
    kept = [f"vtdex eval: {r['kept']} is a published evaluation and stays as it is; this one is {r['file']}"
            for r in (result, sampled) if r is not None and r.get("kept")]
    if args.json:
        print(json.dumps(result if sampled is None else {**result, "sampled": sampled}, indent=2))
        for line in kept:
            print(line, file=sys.stderr)
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{result['task']} / {result['method']} (iteration {result['iteration']}), "
                        f"{result['episodes_per_object']} episodes per object")
    for col in ("split", "object", "success rate", "mean max progress"):
        table.add_column(col)
    for sp, res in result["splits"].items():
        for name, o in res["objects"].items():
            table.add_row(sp, name, f"{100 * o['success_rate']:.1f}%", f"{o['mean_progress_max']:.2f}")
        table.add_row(sp, "[b]all[/b]", f"[b]{100 * res['success_rate']:.1f}%[/b]", "")
    Console().print(table)
    for line in kept:
        print(line)
    print(f"written: {result['file']}")
    if sampled is not None:
        for sp, res in result["splits"].items():
            print(f"{sp}: success {100 * res['success_rate']:.1f}% with the mean action (the benchmark's measure), "
                  f"{100 * sampled['splits'][sp]['success_rate']:.1f}% with sampled actions (as in training)")
        print(f"written: {sampled['file']}")
    return 0


def cmd_view(args) -> int:
    from .view import render_rollout, render_task_image

    if args.steps:
        path = render_rollout(args.task, args.out, args.steps, camera=args.camera, obj=args.object,
                              size=args.size, run_dir=args.run, backend=args.backend, device=args.device)
    else:
        path = render_task_image(args.task, args.out, camera=args.camera, obj=args.object, size=args.size,
                                 run_dir=args.run)
    print(f"written: {path}")
    return 0


def cmd_calibrate(args) -> int:
    from .calibrate import add_feasibility_planner, add_feasibility_policy, calibrate, card_markdown, write_card
    from .planner import PlanReplayError

    quiet = args.json
    command = "vtdex calibrate " + " ".join(sys.argv[2:] if len(sys.argv) > 2 else [f"--task {args.task}"])
    existing = None
    if args.feasibility_planner and not args.feasibility_run:
        print("vtdex calibrate: --feasibility-planner plans with a trained run as its guide; give --feasibility-run "
              "RUN_DIR", file=sys.stderr)
        return 2
    if args.feasibility_run:  # before any rollout: the run must be one of this task
        from .rl.run_config import run_config_from_dir

        run_task = run_config_from_dir(args.feasibility_run).task
        if run_task != args.task:
            print(f"vtdex calibrate: --feasibility-run {args.feasibility_run} is a {run_task!r} run; the card is "
                  f"for {args.task!r} (give --task {run_task})", file=sys.stderr)
            return 2
    if args.feasibility_run and args.out and os.path.exists(os.path.join(args.out, f"{args.task}.json")) \
            and not args.feasibility_only:
        with open(os.path.join(args.out, f"{args.task}.json")) as f:
            existing = json.load(f)
        command = existing.get("command", command)
    if args.feasibility_only:
        if not args.out:
            print("vtdex calibrate: --feasibility-only adds to the card in --out DIR; give --out", file=sys.stderr)
            return 2
        path = os.path.join(args.out, f"{args.task}.json")
        if not os.path.exists(path):
            print(f"vtdex calibrate: no card {path} to add feasibility to; run without --feasibility-only first",
                  file=sys.stderr)
            return 2
        with open(path) as f:
            existing = json.load(f)
        if args.motion == "periodic":
            existing["feasibility_command"] = command
        if "command" not in existing:  # cards written before the command was stored: read it from the Markdown
            md = os.path.join(args.out, f"{args.task}.md")
            m = re.search(r"Produced by `([^`]+)`", open(md).read()) if os.path.exists(md) else None
            if m:
                existing["command"] = m.group(1)
        command = existing.get("command", command)
    objects = tuple(o for o in (args.objects or "").split(",") if o) or None
    try:
        if existing is not None and not args.feasibility_only and not args.feasibility:
            card = existing  # --feasibility-run adds to the card in --out; the chance policies stay as they are
        else:
            card = calibrate(args.task, episodes=args.episodes, seed=args.seed, feasibility=args.feasibility,
                             feasibility_episodes=args.feasibility_episodes, generations=args.generations,
                             population=args.population, nthread=args.threads, resets=args.resets,
                             horizon=args.horizon, objects=objects, card=existing, motion_family=args.motion,
                             keyframes=args.keyframes,
                             log=(lambda *a, **k: None) if quiet else print)
        if args.motion != "periodic" and (args.feasibility or args.feasibility_only):
            card["feasibility_searches"][args.motion]["command"] = "vtdex calibrate " + " ".join(sys.argv[2:])
        if args.feasibility_run and args.feasibility_planner:
            from .planner import PlannerConfig

            add_feasibility_planner(card, args.feasibility_run, objects=objects, episodes=args.feasibility_episodes,
                                    seed=args.feasibility_seed, log=(lambda *a, **k: None) if quiet else print,
                                    config=PlannerConfig(args.planner_samples, args.planner_horizon,
                                                         args.planner_commit, args.planner_backtracks,
                                                         args.planner_noise),
                                    command="vtdex calibrate " + " ".join(sys.argv[2:]))
        elif args.feasibility_run:
            add_feasibility_policy(card, args.feasibility_run, episodes=args.feasibility_episodes,
                                   stochastic=args.feasibility_stochastic, seed=args.feasibility_seed,
                                   log=(lambda *a, **k: None) if quiet else print,
                                   command="vtdex calibrate " + " ".join(sys.argv[2:]))
    except ValueError as e:
        print(f"vtdex calibrate: {e}", file=sys.stderr)
        return 2
    except PlanReplayError as e:  # a planned success that did not replay: nothing is written
        print(f"vtdex calibrate: {e}", file=sys.stderr)
        return 1
    card.setdefault("command", command)
    if args.out:
        js, md = write_card(card, args.out, command)
        if not quiet:
            print(f"written: {js}, {md}")
    if args.json:
        print(json.dumps(card, indent=1))
    else:
        print(card_markdown(card, command))
    return 0


def cmd_curves(args) -> int:
    from .curves import write_curves

    for path in write_curves(args.runs, args.out, evals_dir=args.evals):
        print(f"written: {path}")
    return 0


def cmd_distill(args) -> int:
    from .sim2real.distill import distill

    if args.iterations is not None and args.iterations < 1:
        raise ValueError(f"--iterations must be >= 1, got {args.iterations}")
    d = distill(args.teacher, args.method, out=args.out, resume=args.resume, overwrite=args.overwrite,
                quiet=args.quiet, iterations=args.iterations, max_minutes=args.max_minutes, task=args.task,
                seed=args.seed, num_envs=args.num_envs, image_size=args.image_size, camera=args.camera,
                dr=True if args.dr else (False if args.no_dr else None), object_colors=not args.no_object_colors,
                augment=not args.no_augment, nthread=args.threads, torch_threads=args.torch_threads,
                weights=_weights_dict(args.weights), random_weights=args.random_weights, bf16=args.bf16,
                **({"num_steps_per_env": args.steps_per_env} if args.steps_per_env else {}),
                **({"learning_rate": args.learning_rate} if args.learning_rate else {}))
    print(f"student run folder: {d.run_dir} (iteration {d.iteration}); evaluate it with `vtdex eval {d.run_dir}`")
    if d.interrupted:
        import signal

        print(f"vtdex distill: stopped by {d.interrupted} at iteration {d.iteration} (checkpoint saved); continue "
              f"with `vtdex distill --resume {d.run_dir}`", file=sys.stderr)
        return 128 + int(getattr(signal, d.interrupted))
    return 0


def cmd_export(args) -> int:
    from .sim2real.export import export_run

    path = export_run(args.run_dir, args.format, out=args.out, checkpoint=args.checkpoint)
    print(f"written: {path}")
    return 0


def cmd_publish(args) -> int:
    from .rl.publish import publish_run

    m = publish_run(args.run_dir, args.out, checkpoint=args.checkpoint, resumable=args.resumable,
                    overwrite=args.overwrite)
    size = sum(f["bytes"] for f in m["files"].values())
    print(f"published {m['task']} / {m['method']} at iteration {m['iteration']} to {args.out} "
          f"({len(m['files'])} files, {size / 1e6:.2f} MB, {'resumable' if m['resumable'] else 'policy only'})")
    return 0


def cmd_rehearse(args) -> int:
    from .sim2real.deploy import LoopConfig, SimSourceConfig, rehearse

    src = SimSourceConfig(latency_steps=args.latency, drop_rate=args.drop_rate, voltage_noise=args.voltage_noise,
                          camera_offset=tuple(args.camera_offset), camera_tilt_deg=args.camera_tilt)
    loop = LoopConfig(threshold_v=args.threshold_v,
                      hysteresis_v=tuple(args.hysteresis_v) if args.hysteresis_v else None, max_age_s=args.max_age)
    result = rehearse(args.policy, episodes_per_object=args.episodes, split=args.split, objects=args.object,
                      seed=args.seed, source_config=src, loop_config=loop)
    if args.out:
        from .atomic import atomic_write_json

        atomic_write_json(args.out, result)
    print(json.dumps(result, indent=2) if args.json else
          f"{result['task']} / {result['method']}: success {100 * result['success_rate']:.1f}% over "
          f"{result['episodes']} episodes (latency {args.latency} steps, {100 * args.drop_rate:.0f}% dropped frames); "
          f"watchdog holds {result['holds']} of {result['ticks']} ticks")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vtdex", description="visual-tactile dexterous manipulation benchmark")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("tasks", help="list tasks and their object splits")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser("methods", help="list representation methods")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_methods)

    p = sub.add_parser("train", help="train a PPO policy")
    p.add_argument("--task", default=None, help="task (default bottle_cap; when resuming: the run's)")
    p.add_argument("--method", default=None, help="representation method (default base; when resuming: the run's)")
    p.add_argument("--seed", type=int, default=None, help="seed (default 0; when resuming: the run's)")
    p.add_argument("--preset", default=None, choices=["quick", "paper"], help="default quick")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None, help="total iterations (also when resuming)")
    p.add_argument("--threads", type=int, default=None,
                   help="physics threads (0 = all cores, the default; when resuming: the run's unless given)")
    p.add_argument("--torch-threads", type=int, default=None,
                   help="torch intra-op threads (0 = torch's default; when resuming: the run's unless given)")
    p.add_argument("--action-ema", type=float, default=None,
                   help="joint-target smoothing a in (0, 1]: target = a*new + (1-a)*previous (default 1 = off)")
    p.add_argument("--asymmetric", action="store_true",
                   help="the critic also gets the task's privileged state (controllers, teachers, studies; the "
                        "benchmark's critic sees the actor's inputs)")
    p.add_argument("--symmetric", action="store_true",
                   help="the critic sees only the actor's inputs (the default; kept for older command lines)")
    p.add_argument("--original-noise", choices=("on", "off"), default=None,
                   help="the original's observation / action noise during training (default: on in bottle_cap "
                        "and table_reorient, whose original has it, off elsewhere)")
    p.add_argument("--out", default=None, help="run folder (default runs/<task>/<method>/seed<k>)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue a run from its latest checkpoint: the options the run stores are its own (one "
                        "given that contradicts the run is refused); --iterations, --max-minutes, "
                        "--checkpoint-minutes, --threads, --torch-threads, --render-workers and --device apply to "
                        "the continued run")
    p.add_argument("--overwrite", action="store_true",
                   help="start over in a folder that holds a run (the old one is moved to DIR.old-<timestamp>)")
    p.add_argument("--max-minutes", type=float, default=None, help="stop after this wall time (checkpointed)")
    p.add_argument("--checkpoint-minutes", type=float, default=None, metavar="M",
                   help="rewrite checkpoints/latest.pt at least every M minutes (default 2; 0: only every "
                        "save_interval iterations)")
    p.add_argument("--object", action="append", default=None, metavar="NAME|PATH[@SCALE]",
                   help="object name or a user file: mesh (.obj/.stl), MJCF fragment (.xml) or URDF (.urdf), "
                        "optionally @SCALE (e.g. apple.obj@0.01 for a mesh in cm); repeatable")
    p.add_argument("--object-scale", type=float, default=None, metavar="S",
                   help="scale for every --object file without its own @SCALE (lengths x S)")
    p.add_argument("--no-privileged", action="store_true", help="hand-over: the actor sees no privileged state")
    p.add_argument("--actor-privileged", action="store_true",
                   help="the actor also sees the task's privileged state (a feasibility controller or a "
                        "distillation teacher; not a benchmark method)")
    p.add_argument("--init-from", default=None, metavar="RUN",
                   help="start this new run from the policy, critic and optimizer of RUN (a run folder or "
                        "checkpoint of the same task, method and architecture): fine-tuning, e.g. a "
                        "feasibility specialist on a few --object; iterations count from 0")
    p.add_argument("--task-set", action="append", default=None, metavar="KEY=VALUE",
                   help="change a field of the task's config for a calibration study, e.g. spin_clip=2, or one "
                        "entry of a dict field, e.g. reward_scales.distance=50 (stored in the run; such a run "
                        "is not the benchmark's task); repeatable")
    p.add_argument("--ppo-set", action="append", default=None, metavar="KEY=VALUE",
                   help="change a field of the PPO preset, e.g. desired_kl=0.008, learning_rate=1e-4, "
                        "num_mini_batches=8 or hidden_dims=512,256,128; entropy_coef may be negative, to "
                        "narrow the action std of a fine-tune (stored in the run; the task is unchanged); "
                        "repeatable")
    p.add_argument("--camera", default=None, choices=["ego", "arm", "third"], help="viewpoint of vision methods "
                   "(default ego)")
    p.add_argument("--image-size", type=int, default=None, help="render size (default 224 paper, 112 quick)")
    p.add_argument("--render-workers", type=int, default=None,
                   help="rendering processes (0 = in this process, the default; when resuming: the run's unless given)")
    p.add_argument("--weights", action="append", default=None, metavar="NAME=PATH",
                   help="encoder weights, e.g. vt_mae=runs/pretrain/encoder.pt (default ~/.cache/vtdexmanip/weights)")
    p.add_argument("--random-weights", action="store_true", help="untrained encoders (smoke tests only)")
    p.add_argument("--bf16", action="store_true", help="bf16 autocast for frozen encoders")
    p.add_argument("--dr", action="store_true",
                   help="domain randomization (paper Table 15 noise on proprio and actions, tactile noise 0.1 N, "
                        "object mass, friction, joint damping, actuator gain); stored in the run's config")
    p.add_argument("--dr-set", action="append", default=None, metavar="KEY=VALUE",
                   help="change one DR setting, e.g. object_mass=0.5,1.5, friction=none, action_noise=0.03")
    p.add_argument("--quiet", action="store_true")
    _add_backend_args(p, array_backend=True)
    _tactile_args(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("eval", help="evaluate a run on seen / unseen objects")
    p.add_argument("run_dir")
    p.add_argument("--split", default=None, choices=["seen", "unseen", "both"],
                   help="built-in object split (default: the run's own --object objects, reported as "
                        "'train_objects', for runs trained on them; else both)")
    p.add_argument("--object", action="append", default=None, metavar="NAME|PATH[@SCALE]",
                   help="evaluate on these objects instead (reported as split 'objects'); repeatable")
    p.add_argument("--episodes", type=int, default=100, help="episodes per object")
    p.add_argument("--mean-only", action="store_true",
                   help="evaluate the mean action only (default: also sampled actions, printed side by side)")
    p.add_argument("--stochastic", action="store_true",
                   help="sample actions from the policy's Gaussian as in training (default: the mean action, "
                        "the benchmark's measure); written to eval_stochastic.json")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--seed", type=int, default=12345)
    p.add_argument("--checkpoint", default=None, metavar="PATH",
                   help="evaluate this checkpoint (e.g. RUN_DIR/checkpoints/model_<it>.pt) instead of latest.pt")
    p.add_argument("--threads", type=int, default=None, help="physics threads (0 = all cores; default: the run's)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="write the evaluation into DIR instead of RUN_DIR (a published evaluation in either is "
                        "never replaced: the new one goes beside it as <name>_<timestamp>.json)")
    p.add_argument("--json", action="store_true")
    _tactile_args(p, override=True)
    _add_backend_args(p, default=None, array_backend=True)
    p.set_defaults(func=cmd_eval)

    p = sub.add_parser("calibrate", help="calibration card: zero / random / smoothed-random / feasibility success")
    p.add_argument("--task", default="bottle_cap")
    p.add_argument("--episodes", type=int, default=100, help="episodes per split and policy (spread over objects)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--feasibility", action="store_true", help="also search an open-loop motion per object")
    p.add_argument("--feasibility-episodes", type=int, default=10, help="replays of the found motion per object")
    p.add_argument("--generations", type=int, default=8)
    p.add_argument("--population", type=int, default=32)
    p.add_argument("--resets", type=int, default=4, help="noisy resets per candidate in the feasibility search")
    p.add_argument("--horizon", type=int, default=None, help="search horizon in steps (default: episode length)")
    p.add_argument("--objects", default=None, help="comma-separated objects to search (default: all)")
    p.add_argument("--motion", default="periodic", choices=["periodic", "keyframe"],
                   help="open-loop motion family of the search: periodic (offset, amplitude, phase per joint) or "
                        "keyframe (one-shot: --keyframes action vectors interpolated over the horizon)")
    p.add_argument("--keyframes", type=int, default=6, help="keyframes of a --motion keyframe search")
    p.add_argument("--feasibility-run", default=None, metavar="RUN_DIR",
                   help="evaluate this run (e.g. `vtdex train --actor-privileged`) per object as the card's "
                        "closed-loop feasibility controller; --feasibility-episodes per object; adds to the "
                        "card in --out when there is one")
    p.add_argument("--feasibility-seed", type=int, default=12345,
                   help="seed of --feasibility-run's evaluation resets (default 12345; give another one when a "
                        "checkpoint was chosen on those, so that the card's rates are measured on fresh resets)")
    p.add_argument("--feasibility-stochastic", action="store_true",
                   help="--feasibility-run samples actions from the policy's Gaussian (default: the mean action)")
    p.add_argument("--feasibility-planner", action="store_true",
                   help="plan with --feasibility-run as the guide instead of evaluating it: predictive sampling on "
                        "the simulator itself (vtdexmanip/planner.py), --feasibility-episodes per object of "
                        "--objects (default: the run's own objects, else all), each success replayed open loop")
    p.add_argument("--planner-samples", type=int, default=32, help="rollouts per planning round")
    p.add_argument("--planner-horizon", type=int, default=24, help="steps each rollout looks ahead")
    p.add_argument("--planner-commit", type=int, default=8, help="steps of the best rollout kept per round")
    p.add_argument("--planner-backtracks", type=int, default=64,
                   help="rounds per episode in which every rollout failed and the last kept steps were undone")
    p.add_argument("--planner-noise", type=float, default=1.0,
                   help="scale of the rollouts' deviation from the policy's mean action (1: its own Gaussian)")
    p.add_argument("--feasibility-only", action="store_true",
                   help="only run the feasibility search and merge it into the existing card in --out")
    p.add_argument("--threads", type=int, default=0, help="physics threads (0 = all cores)")
    p.add_argument("--out", default=None, help="folder for <task>.json and <task>.md (e.g. docs/calibration)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("curves", help="learning curves of runs: a CSV per run and a PNG per task")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR|CSV",
                   help="run folders, or curve CSVs written earlier (<task>_<method>.csv) to redraw a figure")
    p.add_argument("--out", required=True, help="folder for <task>_<method>.csv and <task>.png")
    p.add_argument("--evals", default=None, metavar="DIR",
                   help="evaluation markers DIR/<task>_<method>.json for inputs without an eval.json")
    p.set_defaults(func=cmd_curves)

    p = sub.add_parser("view", help="render a task scene to a PNG")
    p.add_argument("--task", default=None, help="default: the --run's task, else bottle_cap")
    p.add_argument("--object", default=None, metavar="NAME|PATH[@SCALE]",
                   help="object to show (default: the --run's first training object, else the first seen one)")
    p.add_argument("--camera", default="ego")
    p.add_argument("--size", type=int, default=480)
    p.add_argument("--steps", type=int, default=0, help="record a rollout of K policy steps (.mp4 or .gif)")
    p.add_argument("--run", default=None, metavar="RUN_DIR", help="roll out this run's policy (default: random)")
    p.add_argument("--out", required=True)
    _add_backend_args(p, default=None)
    p.set_defaults(func=cmd_view)
    p = sub.add_parser("distill", help="distil a state/tactile teacher run into a vision student (DAgger)")
    p.add_argument("--teacher", default=None, metavar="RUN_DIR", help="the teacher's run folder (method t, base, ...)")
    p.add_argument("--method", default=None, help="student method (a vision or visual-tactile one, e.g. v_t)")
    p.add_argument("--task", default=None, help="must be the teacher's task (default: the teacher's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--iterations", type=int, default=None, help="total iterations (default 100; also when resuming)")
    p.add_argument("--steps-per-env", type=int, default=None, help="rollout steps per env and iteration (default 16)")
    p.add_argument("--learning-rate", type=float, default=None, help="default 1e-3")
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--camera", default=None, choices=["ego", "arm", "third"], help="default: the teacher run's")
    p.add_argument("--dr", action="store_true", help="default DR in the student's env (default: the teacher's DR)")
    p.add_argument("--no-dr", action="store_true", help="no DR noise / physics in the student's env")
    p.add_argument("--no-object-colors", action="store_true", help="keep the objects' own colours")
    p.add_argument("--no-augment", action="store_true", help="no image augmentation")
    p.add_argument("--threads", type=int, default=1, help="physics threads")
    p.add_argument("--torch-threads", type=int, default=0)
    p.add_argument("--weights", action="append", default=None, metavar="NAME=PATH")
    p.add_argument("--random-weights", action="store_true")
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--out", default=None, help="student run folder (default runs/<task>/<method>_distilled/seed<k>)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_distill)

    p = sub.add_parser("export", help="export a run's policy (+ frozen encoder + normalisation) to ONNX / TorchScript")
    p.add_argument("run_dir")
    p.add_argument("--format", default="onnx", choices=["onnx", "torchscript"])
    p.add_argument("--out", default=None, help="default RUN_DIR/export/policy.onnx (or .pt)")
    p.add_argument("--checkpoint", default=None, metavar="PATH", help="default RUN_DIR/checkpoints/latest.pt")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("publish", help="copy a run's config, history, evaluations and last checkpoint to a small folder")
    p.add_argument("run_dir")
    p.add_argument("--out", required=True, help="the folder to write (e.g. docs/results/feasibility/TASK)")
    p.add_argument("--checkpoint", default=None, metavar="PATH", help="default RUN_DIR/checkpoints/latest.pt")
    p.add_argument("--resumable", action="store_true",
                   help="keep the full checkpoint (optimizer and simulation state) so `vtdex train --resume` continues it")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out folder")
    p.set_defaults(func=cmd_publish)

    p = sub.add_parser("rehearse", help="run the deployment loop on an exported policy against the simulator")
    p.add_argument("policy", metavar="POLICY_FILE", help="an exported .onnx or .pt file (`vtdex export`)")
    p.add_argument("--episodes", type=int, default=1, help="episodes per object")
    p.add_argument("--split", default="seen", choices=["seen", "unseen"])
    p.add_argument("--object", action="append", default=None, metavar="NAME")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--latency", type=int, default=1, help="sensor latency in policy steps")
    p.add_argument("--drop-rate", type=float, default=0.05, help="probability of a dropped measurement per stream")
    p.add_argument("--voltage-noise", type=float, default=0.02, help="glove voltage noise sigma (V)")
    p.add_argument("--camera-offset", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("DX", "DY", "DZ"))
    p.add_argument("--camera-tilt", type=float, default=0.0, help="camera rotation offset (degrees)")
    p.add_argument("--threshold-v", type=float, default=0.2, help="glove binarization threshold (V)")
    p.add_argument("--hysteresis-v", type=float, nargs=2, default=None, metavar=("LOW", "HIGH"))
    p.add_argument("--max-age", type=float, default=0.1, help="watchdog: oldest usable sensor data (s)")
    p.add_argument("--out", default=None, help="also write the result as JSON here")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_rehearse)
    from .data.cli import register as _reg_data; _reg_data(sub)  # noqa: E702
    from .pretrain.cli import register as _reg_pretrain; _reg_pretrain(sub)  # noqa: E702
    from .bench.cli import register as _reg_bench; _reg_bench(sub)  # noqa: E702  (bench, report)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, NotImplementedError) as err:
        print(f"vtdex {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
