from __future__ import annotations

import os

# Headless rendering for MuJoCo envs (no display on CI machines).
os.environ.setdefault("MUJOCO_GL", "egl")
