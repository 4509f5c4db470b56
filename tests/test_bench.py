"""`vtdex bench` on Ray: a tiny grid on a local Ray with 2 workers (one worker killed mid-run: retried and
resumed to the same final iteration), a rerun that skips every finished run, and a two-node Ray
cluster on 127.0.0.1 (head + a second node started as separate processes) with runs on the second node.

The Ray tests are marked slow (on the shared 2-core machine, at a load average of 10-11: the tiny grid
with its worker kill 65-90 s, the two-node test 35-50 s): `pytest -m slow tests/test_bench.py`. One run
executed without Ray (train, evaluate, record, skip on a rerun) stays in the default suite.
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from vtdexmanip.bench.grid import load_grid  # noqa: E402
from vtdexmanip.bench.records import ATTEMPTS_FILE, BENCH_FILE  # noqa: E402
from vtdexmanip.bench.runner import run_grid  # noqa: E402

SRC = str(Path(__file__).resolve().parents[1] / "src")
ITERATIONS = 6


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = SRC + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("OMP_NUM_THREADS", "1")
    env.pop("RAY_ADDRESS", None)
    return env


def _write_grid(path: Path, out: Path, **over) -> Path:
    grid = {"name": path.stem, "out": str(out), "tasks": ["lever"], "methods": ["base", "t"], "seeds": [0, 1],
            "train": {"preset": "quick", "num_envs": 4, "iterations": ITERATIONS, "checkpoint_minutes": 0.001},
            "eval": {"episodes": 1}, "resources": {"cpus": 1}, "max_retries": 2}
    grid.update(over)
    import yaml

    path.write_text(yaml.safe_dump(grid))
    return path


def _history_iterations(run_dir: str) -> list[int]:
    with open(os.path.join(run_dir, "history.jsonl")) as fh:
        return [json.loads(line)["iteration"] for line in fh if line.strip()]


def test_one_run_without_ray_trains_evaluates_records_and_is_skipped_after(tmp_path):
    from vtdexmanip.bench.runner import execute_run, run_status

    grid = load_grid(str(_write_grid(tmp_path / "one.yaml", tmp_path / "runs", methods=["t"], seeds=[3],
                                     train={"num_envs": 4, "iterations": 2})))
    spec = grid.specs[0]
    assert run_status(spec) == "new"
    rec = execute_run(spec.to_dict())
    assert not ray.is_initialized()
    assert rec["status"] == "done" and rec["iteration"] == 2 and rec["seed"] == 3
    on_disk = json.load(open(os.path.join(spec.run_dir, BENCH_FILE)))
    assert on_disk["config_hash"] == rec["config_hash"] and on_disk["version"] == rec["version"]
    splits = on_disk["eval"]["conditions"]["default"]["splits"]
    assert splits["seen"]["episodes"] == 5 and splits["unseen"]["episodes"] == 10
    assert all(0.0 <= s["success_rate"] <= 1.0 for s in splits.values())
    cfg = json.load(open(os.path.join(spec.run_dir, "config.json")))["run"]
    assert (cfg["nthread"], cfg["torch_threads"]) == (1, 1)  # threads from the run's 1-CPU share
    log: list[str] = []
    summary = run_grid(grid, log=log.append)
    assert summary["skipped"] == [spec.name] and not ray.is_initialized()


@pytest.fixture(scope="module")
def tiny_grid(tmp_path_factory):
    """The tiny grid, run once on a local Ray with 2 CPUs while one run's worker is killed."""
    root = tmp_path_factory.mktemp("bench")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    grid = load_grid(str(_write_grid(root / "tiny.yaml", root / "runs")))
    victim = next(s for s in grid.specs if s.method == "base" and s.seed == 0)
    killed = {}

    def killer():
        attempts = os.path.join(victim.run_dir, ATTEMPTS_FILE)
        deadline = time.time() + 240
        while time.time() < deadline and not killed:
            try:
                rows = _history_iterations(victim.run_dir)
                with open(attempts) as fh:
                    pid = json.loads(fh.readline())["pid"]
            except (OSError, ValueError, KeyError):
                rows, pid = [], None
            if pid and len(rows) >= 2 and rows[-1] < ITERATIONS:
                os.kill(pid, signal.SIGKILL)  # the Ray worker executing the run
                killed.update(pid=pid, at=rows[-1])
                return
            time.sleep(0.03)

    thread = threading.Thread(target=killer, daemon=True)
    thread.start()
    log: list[str] = []
    t0 = time.time()
    summary = run_grid(grid, num_cpus=2, log=log.append)
    thread.join(timeout=5)
    return {"grid": grid, "summary": summary, "log": log, "killed": killed, "victim": victim, "root": root,
            "seconds": time.time() - t0}


@pytest.mark.slow
def test_tiny_grid_runs_every_cell_and_a_killed_worker_resumes(tiny_grid):
    summary, grid = tiny_grid["summary"], tiny_grid["grid"]
    assert summary["failed"] == [] and len(summary["done"]) == 4, tiny_grid["log"]
    assert not ray.is_initialized()  # the embedded Ray is shut down again
    assert tiny_grid["killed"], "the run finished before its worker could be killed"
    for spec in grid.specs:
        rec = json.load(open(os.path.join(spec.run_dir, BENCH_FILE)))
        assert rec["iteration"] == ITERATIONS and rec["status"] == "done"
        assert rec["version"] and rec["config_hash"] and rec["fingerprint"] == spec.fingerprint()
        cond = rec["eval"]["conditions"]["default"]["splits"]
        assert set(cond) == {"seen", "unseen"}
        assert cond["seen"]["episodes"] == 5 and cond["unseen"]["episodes"] == 10  # 1 per lever object
        assert _history_iterations(spec.run_dir) == list(range(1, ITERATIONS + 1))
    victim = tiny_grid["victim"]
    attempts = [json.loads(line) for line in open(os.path.join(victim.run_dir, ATTEMPTS_FILE))]
    assert len(attempts) == 2, attempts
    assert attempts[0]["pid"] == tiny_grid["killed"]["pid"] and attempts[1]["pid"] != attempts[0]["pid"]
    assert attempts[1]["status"] == "resume" and attempts[1]["start_iteration"] >= 1
    # the resumed process continued from the checkpoint: two TensorBoard event files, no repeated rows
    assert len([f for f in os.listdir(victim.run_dir) if f.startswith("events.out")]) == 2
    for spec in grid.specs:
        if spec is not victim:
            assert len(open(os.path.join(spec.run_dir, ATTEMPTS_FILE)).readlines()) == 1
    # the children of the killed worker are gone too (no training process left on the folder)
    assert not os.path.exists(f"/proc/{tiny_grid['killed']['pid']}")


@pytest.mark.slow
def test_rerun_skips_finished_runs_without_starting_ray(tiny_grid):
    log: list[str] = []
    t0 = time.time()
    summary = run_grid(tiny_grid["grid"], num_cpus=2, log=log.append)
    assert summary["skipped"] == [s.name for s in tiny_grid["grid"].specs] and summary["done"] == []
    assert not ray.is_initialized() and time.time() - t0 < 5
    # a changed grid entry (more iterations) is not "finished": it would resume, not skip
    grid2 = load_grid(str(_write_grid(tiny_grid["root"] / "tiny2.yaml", tiny_grid["root"] / "runs",
                                      train={"num_envs": 4, "iterations": ITERATIONS + 1})))
    from vtdexmanip.bench.runner import run_status

    assert {run_status(s) for s in grid2.specs} == {"resume"}


@pytest.mark.slow
def test_report_of_the_tiny_grid_has_four_cells(tiny_grid, tmp_path):
    import csv

    from vtdexmanip.bench.report import write_report

    written = write_report(str(tiny_grid["root"] / "runs"), str(tmp_path / "rep"))
    assert any(p.endswith("figure3.png") for p in written)
    rows = list(csv.DictReader(open(tmp_path / "rep" / "table2.csv")))
    ours = [r for r in rows if r["task"] == "lever" and r["method"] in ("base", "t")]
    assert len(ours) == 2  # 2 methods x (seen, unseen) = 4 cells
    for r in ours:
        assert r["n_seeds"] == "2" and r["seeds"] == "0 1" and r["seen_mean"] != "" and r["unseen_mean"] != ""
        assert r["episodes_seen"] == "5" and r["episodes_unseen"] == "10"
    base = next(r for r in ours if r["method"] == "base")
    assert base["paper_seen_mean"] == "5.8" and base["paper_unseen_mean"] == "2.2"  # Table 2, Lever / Base


# -- a real two-node cluster ------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _processes_with(marker: str) -> set[int]:
    """Processes whose command line names `marker` (our cluster's temp dir), and their descendants."""
    table = {}
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            cmd = open(f"/proc/{p}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace")
            ppid = int(open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        table[int(p)] = (ppid, cmd)
    mine = {p for p, (_, cmd) in table.items() if marker in cmd and p != os.getpid()}
    grew = True
    while grew:
        grew = False
        for p, (ppid, _) in table.items():
            if ppid in mine and p not in mine:
                mine.add(p)
                grew = True
    return mine


def _stop_cluster(marker: str) -> None:
    """Stop only this test's Ray processes, by id (`ray stop` would stop every Ray on the machine)."""
    pids = _processes_with(marker)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for p in pids:
            try:
                os.kill(p, sig)
            except OSError:
                pass
        time.sleep(2 if sig == signal.SIGTERM else 0)
        pids = _processes_with(marker)
        if not pids:
            return


@pytest.mark.slow  # two more Ray nodes: about 35 s on the shared 2-core machine
def test_two_node_cluster_runs_on_the_second_node(tmp_path):
    ray_bin = os.path.join(os.path.dirname(sys.executable), "ray")
    temp_dir = f"/tmp/vtdex_ray_{os.getpid()}_{secrets.token_hex(3)}"  # short: Ray's socket paths
    token = tmp_path / "token"
    token.write_text(secrets.token_hex(32))
    env = {**_env(), "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token)}
    port = _free_port()
    address = f"127.0.0.1:{port}"
    try:
        subprocess.run([ray_bin, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--num-cpus=1",
                        "--include-dashboard=false", "--disable-usage-stats", f"--temp-dir={temp_dir}"],
                       env=env, check=True, capture_output=True, timeout=120)
        subprocess.run([ray_bin, "start", f"--address={address}", "--node-ip-address=127.0.0.1", "--num-cpus=1",
                        "--resources", json.dumps({"node2": 1}), "--disable-usage-stats"],
                       env=env, check=True, capture_output=True, timeout=120)
        grid = _write_grid(tmp_path / "two.yaml", tmp_path / "runs", methods=["base"],
                           train={"num_envs": 4, "iterations": 2}, eval={"episodes": 0})
        out = subprocess.run([sys.executable, "-m", "vtdexmanip.cli", "bench", str(grid), "--address", address],
                             env=env, capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stdout + out.stderr
        nodes = subprocess.run([sys.executable, "-c", (
            "import json, ray; ray.init(address=%r, log_to_driver=False, configure_logging=False); "
            "print(json.dumps({n['NodeID']: n['Resources'] for n in ray.nodes() if n['Alive']}))") % address],
            env=env, capture_output=True, text=True, timeout=120)
        resources = json.loads(nodes.stdout.strip().splitlines()[-1])
        second = [nid for nid, res in resources.items() if "node2" in res]
        assert len(resources) == 2 and len(second) == 1
        used = {json.load(open(tmp_path / "runs" / "lever" / "base" / f"seed{k}" / BENCH_FILE))["node_id"]
                for k in (0, 1)}
        assert second[0] in used and used <= set(resources), (used, resources)
    finally:
        _stop_cluster(temp_dir)
