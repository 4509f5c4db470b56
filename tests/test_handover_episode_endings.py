"""scripts/handover_episode_endings.py reads a hand-over run on one object, says how close the object came to the
goal, and splits the failures into falls and time-outs that add up."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCRIPT = os.path.join(ROOT, "scripts", "handover_episode_endings.py")
PUBLISHED = os.path.join(ROOT, "docs", "results", "feasibility")


def test_failures_are_falls_or_time_outs_and_add_up():
    run = os.path.join(PUBLISHED, "handover")
    out = subprocess.run([sys.executable, SCRIPT, run, "--object", "wood_block", "--episodes", "6", "--num-envs",
                          "6", "--seed", "5"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0].startswith("6 episodes (mean actions) on wood_block: success"), out.stdout
    rate = float(re.search(r"success ([\d.]+) %", lines[0]).group(1))
    failed = round(6 * (1 - rate / 100))
    assert failed > 0, out.stdout  # the generalist solves the wood block in about a third of its episodes
    m = re.search(r"failures (\d+): (\d+) fell, (\d+) ran out of time; closest approach median ([\d.]+) cm",
                  out.stdout)
    assert m is not None, out.stdout
    assert int(m.group(1)) == failed == int(m.group(2)) + int(m.group(3)), out.stdout
    assert float(m.group(4)) >= 3.0, out.stdout  # a failure never came within the 3 cm success radius


def test_a_run_of_another_task_is_refused_by_name():
    run = os.path.join(PUBLISHED, "inhand_reorient")
    out = subprocess.run([sys.executable, SCRIPT, run], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "is a 'inhand_reorient' run; this script reads handover runs" in out.stderr
