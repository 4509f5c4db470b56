"""`vtdex bench GRID.yaml`: the runs of a grid as Ray tasks, on a local Ray or a cluster (``--address``).

Each run is one Ray task with the grid's resources (CPUs, GPUs, custom resources). The task trains and evaluates in a
child process (`bench.job`: ``vtdex train ...`` with ``--threads``/``--torch-threads`` and
``OMP_NUM_THREADS`` set to the run's CPU share, then the evaluation), then writes ``bench.json`` (results, package version, git commit, config hash, node,
attempts) atomically into the run folder.

Restart rules, so that a grid can be rerun at any time:
- a run whose ``bench.json`` matches its grid entry (the same fingerprint) is skipped;
- a run folder holding a run is continued with ``vtdex train --resume`` (same iteration counter, from
  ``checkpoints/latest.pt``);
- a worker process (or node) that dies makes Ray run the task again (``max_retries``), and so does a
  training process stopped by a signal (`RunInterrupted`); an error (bad option, missing weights) is
  reported once and not retried. The training
  child gets SIGTERM when its worker dies (``PR_SET_PDEATHSIG``) and saves ``latest.pt`` after its
  current iteration; the retry waits for it on the run folder's lock (an ``flock`` that the child
  inherits) and resumes from that checkpoint, to the same final iteration.

Run folders must be on a file system that every node sees (one machine, or a shared mount).
"""

from __future__ import annotations

import fcntl
import json
import os
import signal
import socket
import subprocess
import sys
import time

from ..atomic import atomic_write_json
from .grid import Grid, RunSpec
from .job import EVAL_FILE
from .records import (ATTEMPTS_FILE, BENCH_FILE, LOG_FILE, config_hash, git_commit, history_last_iteration,
                      package_version, read_json)

LOCK_FILE = ".bench.lock"
SPEC_FILE = "bench_spec.json"


class RunFailed(RuntimeError):
    """A run's training or evaluation process failed (not retried: the same error would come back)."""


class RunInterrupted(RuntimeError):
    """A run's process was stopped by a signal (SIGTERM / SIGINT after saving its checkpoint, or SIGKILL, e.g.
    the kernel's out-of-memory killer): retried like a lost worker, and the retry resumes the run."""


# -- status of a run folder ------------------------------------------------------------------------------------
def run_status(spec: RunSpec) -> str:
    """done (bench.json matches the grid entry), resume (the folder holds a run) or new."""
    rec = read_json(os.path.join(spec.run_dir, BENCH_FILE))
    if rec is not None and rec.get("fingerprint") == spec.fingerprint():
        return "done"
    if os.path.isfile(os.path.join(spec.run_dir, "config.json")):
        return "resume"
    return "new"


# -- inside the Ray task -------------------------------------------------------------------------------------------
def _set_parent_death_signal() -> None:
    """Runs in the child between fork and exec: SIGTERM when the Ray worker that started it dies."""
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:  # not Linux: the child outlives a killed worker, the retry waits for it on the lock
        pass


def _child_env(threads: int) -> dict:
    env = dict(os.environ)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[key] = str(threads)
    src = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = src + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("RAY_ADDRESS", None)
    return env


def _run_child(argv: list[str], spec: RunSpec, lock_fd: int, what: str) -> None:
    log_path = os.path.join(spec.run_dir, LOG_FILE)
    with open(log_path, "a") as log:
        log.write(f"\n=== {time.strftime('%Y-%m-%d %H:%M:%S')} {what}: {' '.join(argv)}\n")
        log.flush()
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=_child_env(spec.threads),
                                pass_fds=(lock_fd,), preexec_fn=_set_parent_death_signal,
                                cwd=os.path.dirname(spec.run_dir))
        code = proc.wait()
    if code != 0:
        with open(log_path) as fh:
            tail = "".join(fh.readlines()[-15:])
        error = RunInterrupted if code < 0 or code in (130, 128 + signal.SIGTERM) else RunFailed
        raise error(f"{spec.name}: {what} exited with code {code} (log {log_path}):\n{tail}")


def execute_run(spec_dict: dict) -> dict:
    """Train (or resume), evaluate and record one run; the body of the Ray task."""
    spec = RunSpec.from_dict(spec_dict)
    os.makedirs(spec.run_dir, exist_ok=True)
    import ray

    # outside a Ray worker (a direct call) there is no node; asking would start a Ray instance
    node_id = ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    lock_fd = os.open(os.path.join(spec.run_dir, LOCK_FILE), os.O_RDWR | os.O_CREAT, 0o644)
    try:
        t_wait = time.time()
        fcntl.flock(lock_fd, fcntl.LOCK_EX)  # a dead attempt's training child may still be saving
        waited = time.time() - t_wait
        status = run_status(spec)
        if status == "done":  # another attempt finished it meanwhile
            return {**read_json(os.path.join(spec.run_dir, BENCH_FILE)), "skipped": True}
        start_it = history_last_iteration(spec.run_dir)
        attempt = {"time": time.strftime("%Y-%m-%dT%H:%M:%S"), "node_id": node_id, "host": socket.gethostname(),
                   "pid": os.getpid(), "status": status, "start_iteration": start_it,
                   "lock_wait_s": round(waited, 2)}
        with open(os.path.join(spec.run_dir, ATTEMPTS_FILE), "a") as fh:
            fh.write(json.dumps(attempt) + "\n")
        atomic_write_json(os.path.join(spec.run_dir, SPEC_FILE), spec.to_dict())
        t0 = time.time()
        _run_child([sys.executable, "-m", "vtdexmanip.bench.job", "run", spec.run_dir,
                    os.path.join(spec.run_dir, SPEC_FILE)], spec, lock_fd, "train + eval")
        seconds = time.time() - t0
        target = spec.estimate()["iterations"]
        final = history_last_iteration(spec.run_dir)
        config = read_json(os.path.join(spec.run_dir, "config.json")) or {}
        record = {
            "format": "vtdexmanip-bench-1", "grid": spec.grid, "name": spec.name, "task": spec.task,
            "method": spec.method, "seed": spec.seed, "variant": spec.variant, "fingerprint": spec.fingerprint(),
            "version": package_version(), "git_commit": git_commit(), "config_hash": config_hash(config),
            "iteration": final, "target_iterations": target, "node_id": node_id, "host": socket.gethostname(),
            "seconds_this_attempt": round(seconds, 1), "spec": spec.to_dict(),
            "attempts": _read_attempts(spec.run_dir),
        }
        if final < target:
            # stopped by max_minutes: left resumable, without a bench.json (a rerun continues it)
            return {**record, "status": "incomplete"}
        record["eval"] = read_json(os.path.join(spec.run_dir, EVAL_FILE)) if spec.episodes > 0 else None
        record["status"] = "done"
        atomic_write_json(os.path.join(spec.run_dir, BENCH_FILE), record)
        return record
    finally:
        os.close(lock_fd)


def _read_attempts(run_dir: str) -> list[dict]:
    rows = []
    try:
        with open(os.path.join(run_dir, ATTEMPTS_FILE)) as fh:
            for line in fh:
                try:
                    rows.append(json.loads(line))
                except ValueError:
                    continue
    except OSError:
        pass
    return rows


# -- the driver ----------------------------------------------------------------------------------------------------
def _fmt_seconds(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def dry_run(grid: Grid, max_concurrent: int | None, slots: float | None, log=print) -> dict:
    """List the runs, their status and estimated cost; nothing is started."""
    total_s, todo_s, rows = 0.0, 0.0, []
    log(f"grid {grid.name} ({grid.path}): {len(grid.specs)} runs in {grid.out}")
    for spec in grid.specs:
        est, status = spec.estimate(), run_status(spec)
        total_s += est["seconds"]
        remaining = 0.0 if status == "done" else est["seconds"] * (
            1 - min(history_last_iteration(spec.run_dir), est["iterations"]) / max(est["iterations"], 1) * 0.95)
        todo_s += remaining
        rows.append((spec, est, status))
        log(f"  {status:6s} {spec.name:42s} {est['iterations']:6d} it x {est['num_envs']:4d} envs = "
            f"{est['train_env_steps'] / 1e6:7.2f}M steps + eval {est['eval_env_steps'] / 1e3:6.0f}k steps  "
            f"~{_fmt_seconds(est['seconds'])}  [{spec.cpus:g} CPU{', %g GPU' % spec.gpus if spec.gpus else ''}]")
    cpus = grid.specs[0].cpus if grid.specs else 1
    have = slots or os.cpu_count() or 1
    parallel = max(1, int(have // cpus))
    if max_concurrent:
        parallel = min(parallel, max_concurrent)
    log(f"estimated cost: {_fmt_seconds(total_s)} of run time in all, {_fmt_seconds(todo_s)} still to do; "
        f"wall time about {_fmt_seconds(todo_s / parallel)} with {parallel} run{'s' if parallel > 1 else ''} at a "
        f"time ({have} CPUs / {cpus:g} per run" + (f"; this machine has fewer CPUs than a run asks for: run it "
                                                  "on a cluster with --address" if cpus > have else "") + ")")
    return {"runs": len(rows), "total_seconds": total_s, "remaining_seconds": todo_s, "parallel": parallel,
            "statuses": {s.name: st for s, _, st in rows}}


def _bar(done: int, total: int, width: int = 24) -> str:
    filled = int(width * done / max(total, 1))
    return "[" + "#" * filled + "-" * (width - filled) + f"] {done}/{total}"


def _result_line(rec: dict) -> str:
    parts = []
    ev = (rec.get("eval") or {}).get("conditions", {})
    for cname, cond in ev.items():
        vals = " ".join(f"{sp} {100 * r['success_rate']:.1f}%" for sp, r in cond["splits"].items())
        parts.append(vals if cname == "default" else f"{cname}: {vals}")
    attempts = len(rec.get("attempts") or [])
    node = (rec.get("node_id") or "?")[:8]
    return (f"{rec['name']}: iteration {rec['iteration']}, " + ("; ".join(parts) or "not evaluated")
            + f" (node {node}, {attempts} attempt{'s' if attempts != 1 else ''})")


def run_grid(grid: Grid, address: str | None = None, max_concurrent: int | None = None,
             num_cpus: int | None = None, log=print) -> dict:
    """Execute the grid's unfinished runs on Ray; returns {"done": [...], "failed": [...], "skipped": [...]}."""
    summary = {"done": [], "failed": [], "skipped": [], "incomplete": []}
    todo = []
    for spec in grid.specs:
        if run_status(spec) == "done":
            summary["skipped"].append(spec.name)
        else:
            todo.append(spec)
    log(f"grid {grid.name}: {len(grid.specs)} runs, {len(summary['skipped'])} finished (skipped), "
        f"{len(todo)} to run")
    if not todo:
        return summary
    import ray

    started = False
    if not ray.is_initialized():
        kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address:
            _check_reachable(address)
            try:
                ray.init(address=address, **kwargs)
            except (ConnectionError, RuntimeError) as err:
                raise ValueError(f"cannot connect to a Ray cluster at {address} ({str(err).splitlines()[0]}); start "
                                 "one with `ray start --head --port=PORT` (and `ray start --address=HEAD:PORT` on "
                                 "the other machines), or leave out --address for a local Ray") from None
        else:
            ray.init(address="local", num_cpus=num_cpus, **kwargs)
        started = True
    try:
        _check_feasible(ray, todo)
        remote = ray.remote(execute_run)
        pending: dict = {}
        queue = list(todo)
        limit = max_concurrent or len(queue)
        finished = 0
        t0 = time.time()
        while queue or pending:
            while queue and len(pending) < limit:
                spec = queue.pop(0)
                ref = remote.options(num_cpus=spec.cpus, num_gpus=spec.gpus, resources=spec.custom or None,
                                     max_retries=spec.max_retries, retry_exceptions=[RunInterrupted],
                                     name=f"vtdex:{spec.name}").remote(spec.to_dict())
                pending[ref] = spec
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                spec = pending.pop(ref)
                finished += 1
                try:
                    rec = ray.get(ref)
                except Exception as err:  # noqa: BLE001 - RunFailed inside RayTaskError, or a worker lost
                    summary["failed"].append(spec.name)
                    cause = getattr(err, "cause", None) or err
                    log(f"{_bar(finished, len(todo))} FAILED {spec.name}: {str(cause).strip()}")
                    continue
                if rec.get("status") == "incomplete":
                    summary["incomplete"].append(spec.name)
                    log(f"{_bar(finished, len(todo))} stopped {spec.name} at iteration {rec['iteration']} of "
                        f"{rec['target_iterations']} (max_minutes); rerun the grid to continue it")
                    continue
                summary["done"].append(spec.name)
                log(f"{_bar(finished, len(todo))} {_result_line(rec)}  [{_fmt_seconds(time.time() - t0)}]")
    finally:
        if started:
            ray.shutdown()
    return summary


def _check_reachable(address: str) -> None:
    """Fail at once on a HOST:PORT nobody listens on (Ray itself retries for minutes)."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return  # "auto", ray://... : left to Ray
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as err:
        raise ValueError(f"no Ray cluster answers at {address} ({err}); start one with `ray start --head "
                         f"--port={port}` (and `ray start --address=HEAD:{port}` on the other machines), or leave "
                         "out --address for a local Ray") from None


def _check_feasible(ray, specs: list[RunSpec]) -> None:
    """A run that no node can host would wait forever: say so at once."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    for spec in specs:
        need = {"CPU": spec.cpus, "GPU": spec.gpus, **spec.custom}
        need = {k: v for k, v in need.items() if v}
        if not any(all(n.get("Resources", {}).get(k, 0) >= v for k, v in need.items()) for n in nodes):
            have = [{k: v for k, v in n.get("Resources", {}).items() if k in need} for n in nodes]
            raise ValueError(f"no Ray node can run {spec.name}: it needs {need}, the nodes have {have}; lower "
                             "resources in the grid file or add nodes")
