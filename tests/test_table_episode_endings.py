"""scripts/table_episode_endings.py reads a specialist on its own objects (it once measured every seen object)."""

import os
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
