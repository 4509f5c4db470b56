"""scripts/inhand_episode_endings.py reads a specialist on its own object and names why its failures ended."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "inhand_episode_endings.py")
TEA = os.path.join(ROOT, "docs", "results", "feasibility", "specialists", "inhand_reorient_tea_box")


def test_failures_are_broken_down_into_causes_that_add_up():
    out = subprocess.run([sys.executable, SCRIPT, TEA, "--episodes", "6", "--num-envs", "6", "--seed", "5",
                          "--stochastic"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert first.startswith("6 episodes (sampled actions) on tea_box: success"), out.stdout
    rate = float(re.search(r"success ([\d.]+) %", first).group(1))
    failed = round(6 * (1 - rate / 100))
    assert failed > 0, out.stdout  # the 45 % specialist, sampled, on seed 5: some of its first episodes fail
    m = re.search(r"failures (\d+): (\d+) ran out of time, (\d+) drifted, (\d+) tilted, (\d+) dropped", out.stdout)
    assert m is not None, out.stdout
    assert int(m.group(1)) == failed and sum(int(g) for g in m.groups()[1:]) == failed, out.stdout


def test_a_run_of_another_task_is_refused_by_name():
    run = os.path.join(ROOT, "docs", "results", "feasibility", "table_reorient")
    out = subprocess.run([sys.executable, SCRIPT, run], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "is a 'table_reorient' run; this script reads inhand_reorient runs" in out.stderr
