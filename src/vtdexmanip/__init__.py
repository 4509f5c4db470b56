"""vtdexmanip: visual-tactile dexterous manipulation on MuJoCo."""

import os as _os

# Offscreen rendering on headless machines: EGL unless the user chose a backend (must precede `import mujoco`).
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

# OpenMP threads that spin while they wait for work make torch collapse when another process shares the
# cores (one quick PPO iteration: 0.72 s alone, 12.5 s beside a second training). Passive waiting keeps
# the speed of a run alone and removes the collapse (benchmarks/shared_cores.py). It must be set before
# torch loads OpenMP; a user's own OMP_WAIT_POLICY wins. VTDEX_LEGACY_THREADS=1 leaves every library at
# its defaults (the benchmark's baseline).
if not _os.environ.get("VTDEX_LEGACY_THREADS"):
    _os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
