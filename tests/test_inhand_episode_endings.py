"""scripts/inhand_episode_endings.py reads a specialist on its own object, a generalist on the seen split, and
names why the failed episodes ended."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "inhand_episode_endings.py")
PUBLISHED = os.path.join(ROOT, "docs", "results", "feasibility")


def test_specialist_is_measured_on_its_own_object():
    run = os.path.join(PUBLISHED, "specialists", "inhand_reorient_mug")
    out = subprocess.run([sys.executable, SCRIPT, run, "--episodes", "2", "--num-envs", "2"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[0].startswith("2 episodes (mean actions) on mug: success"), out.stdout


def test_failures_are_broken_down_into_causes_that_add_up():
    run = os.path.join(PUBLISHED, "inhand_reorient")  # the generalist (no --object): the seen split
    out = subprocess.run([sys.executable, SCRIPT, run, "--episodes", "10", "--num-envs", "10", "--seed", "5",
                          "--stochastic"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert first.startswith("10 episodes (sampled actions) on ") and "rubiks_cube" in first, out.stdout
    rate = float(re.search(r"success ([\d.]+) %", first).group(1))
    failed = round(10 * (1 - rate / 100))
    assert failed > 0, out.stdout  # the generalist, sampled, on seed 5: some of its first episodes fail
    m = re.search(r"failures (\d+): (\d+) ran out of time, (\d+) drifted, (\d+) tilted, (\d+) dropped", out.stdout)
    assert m is not None, out.stdout
    assert int(m.group(1)) == failed and sum(int(g) for g in m.groups()[1:]) == failed, out.stdout


def test_a_run_of_another_task_is_refused_by_name():
    run = os.path.join(PUBLISHED, "table_reorient")
    out = subprocess.run([sys.executable, SCRIPT, run], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "is a 'table_reorient' run; this script reads inhand_reorient runs" in out.stderr
