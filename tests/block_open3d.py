"""Make `import open3d` fail as it does on a machine without the system's libusb-1.0, even where it works.

A pytest plugin (`python -m pytest -p tests.block_open3d ...`) or a plain import before anything imports
open3d: it puts a finder first on `sys.meta_path` that raises the ImportError open3d's wheel raises there.
tests/test_optional.py runs the suite's open3d tests and `insertkit doctor` under it.
"""

from __future__ import annotations

import sys

MESSAGE = "libusb-1.0.so.0: cannot open shared object file: No such file or directory (tests/block_open3d.py)"


class _BlockOpen3d:
    @staticmethod
    def find_spec(name: str, path=None, target=None):
        if name == "open3d" or name.startswith("open3d."):
            raise ImportError(MESSAGE)
        return None


if not any(isinstance(f, _BlockOpen3d) for f in sys.meta_path):
    sys.meta_path.insert(0, _BlockOpen3d())
