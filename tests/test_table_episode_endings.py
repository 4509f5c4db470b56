"""scripts/table_episode_endings.py reads a specialist on its own objects (it once measured every seen object)."""

import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SOUP = os.path.join(ROOT, "docs", "results", "feasibility", "specialists", "table_reorient_soup_can")


def test_specialist_is_measured_on_its_own_object():
    out = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "table_episode_endings.py"), SOUP,
                          "--episodes", "2", "--num-envs", "2"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert "2 episodes (mean actions) on soup_can: success" in first, out.stdout
    assert "tuna_can" not in out.stdout


def test_generalist_is_measured_on_the_seen_split():
    run = os.path.join(ROOT, "docs", "results", "feasibility", "table_reorient")  # no --object: objects is None
    out = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "table_episode_endings.py"), run,
                          "--episodes", "2", "--num-envs", "10"], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    first = out.stdout.splitlines()[0]
    assert first.startswith("2 episodes (mean actions) on ") and "rubiks_cube" in first and "tuna_can" in first


def test_failures_are_broken_down_into_causes_that_add_up():
    run = os.path.join(ROOT, "docs", "results", "feasibility", "table_reorient")
    out = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "table_episode_endings.py"), run,
                          "--episodes", "4", "--num-envs", "10", "--stochastic"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rate = float(re.search(r"success ([\d.]+) %", out.stdout).group(1))
    failed = round(4 * (1 - rate / 100))
    m = re.search(r"failures (\d+): (\d+) ran out of time .* (\d+) slid away "
                  r"\(closest approach median [\d.na]+ rad, .*\), (\d+) tipped over", out.stdout)
    assert failed > 0, out.stdout  # the generalist, sampled, on seed 5: its first episodes fail
    assert m is not None, out.stdout
    assert int(m.group(1)) == failed and sum(int(g) for g in m.groups()[1:]) == failed, out.stdout
