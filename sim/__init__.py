"""insertkit.sim"""

import os

# Headless rendering by default, before any module of this package imports mujoco (it reads MUJOCO_GL
# once, at import). The policy API and the last-mile executor no longer import the simulator, so they
# no longer set it on the simulator's behalf.
os.environ.setdefault("MUJOCO_GL", "egl")
