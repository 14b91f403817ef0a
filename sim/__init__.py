"""insertkit.sim"""

import os

# The one place the library picks MuJoCo's OpenGL backend: headless EGL unless the user chose one.
# MuJoCo reads MUJOCO_GL once, when `mujoco` is first imported, to choose the context `mujoco.Renderer`
# uses; set after that import it is silently ignored, and the default (GLFW) needs a display. A package's
# __init__ runs before any of its modules, and every insertkit module that uses mujoco is in this package
# or reaches mujoco only through it (tests/test_render.py checks the first import sees the variable). The
# policy API and the last-mile executor do not import the simulator, so they do not set it. Entry points
# that import mujoco themselves before any insertkit module set it too: the CLI (tools/cli.py), the
# test suite (tests/conftest.py) and benchmarks/sim_speed.py.
os.environ.setdefault("MUJOCO_GL", "egl")
