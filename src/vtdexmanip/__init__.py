"""vtdexmanip: visual-tactile dexterous manipulation on MuJoCo."""

import os as _os

# Offscreen rendering on headless machines: EGL unless the user chose a backend (must precede `import mujoco`).
if "MUJOCO_GL" not in _os.environ and not _os.environ.get("DISPLAY"):
    _os.environ["MUJOCO_GL"] = "egl"

__version__ = "0.1.0"
