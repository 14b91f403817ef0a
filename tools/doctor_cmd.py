"""`insertkit doctor`: which optional parts work on this machine, and the one-line fix for each that does not.

Informational: it always exits 0. The probes are plain functions so that the test suite decides its skips
with the same code (tests/conftest.py) and says the same fix.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.table import Table

from insertkit.tools.console import cli_console, table_console

app = typer.Typer(
    help="List the optional parts (depth ICP, rendering, detector weights, torch CPU, benchmark peers).",
    invoke_without_command=True,
)
console = cli_console()

LIBUSB = "libusb-1.0.so.0"
LIBUSB_FIX = "apt-get install libusb-1.0-0 (Debian/Ubuntu; .ci/run does it)"
RENDER_TIMEOUT_S = 120.0
# A 16 x 16 offscreen render of an empty model: what the cameras need, in a child process because a broken
# GL stack can abort the interpreter rather than raise.
RENDER_PROBE = (
    "import mujoco; m = mujoco.MjModel.from_xml_string('<mujoco/>'); r = mujoco.Renderer(m, 16, 16); "
    "d = mujoco.MjData(m); mujoco.mj_forward(m, d); r.update_scene(d); r.render(); r.close()"
)


@dataclass(frozen=True)
class Check:
    """One optional part: what it enables, whether it works here, what was found, and the fix if not."""

    part: str
    enables: str
    ok: bool
    detail: str
    fix: str = ""

    @property
    def status(self) -> str:
        return "ok" if self.ok else "missing"


def check_libusb() -> Check:
    """The system library open3d's Linux wheel links; a bare image often lacks it."""
    import ctypes

    enables = "open3d's import (Linux)"
    if not sys.platform.startswith("linux"):
        return Check("libusb-1.0", enables, True, f"not needed on {sys.platform}")
    try:
        ctypes.CDLL(LIBUSB)
    except OSError as exc:
        return Check("libusb-1.0", enables, False, str(exc), LIBUSB_FIX)
    return Check("libusb-1.0", enables, True, f"{LIBUSB} loads")


def check_open3d() -> Check:
    """open3d actually imported (the depth ICP of `track diagnose --icp`, tracker/icp.py)."""
    enables = "depth ICP (track diagnose --icp)"
    try:
        import open3d
    except ModuleNotFoundError as exc:
        if exc.name == "open3d":
            return Check("open3d", enables, False, "not installed", "pip install open3d-cpu")
        return Check("open3d", enables, False, f"cannot be imported ({exc})", "pip install open3d-cpu")
    except (ImportError, OSError) as exc:
        fix = LIBUSB_FIX if "libusb" in str(exc) else "pip install --force-reinstall open3d-cpu"
        return Check("open3d", enables, False, f"cannot be imported ({exc})", fix)
    return Check("open3d", enables, True, f"open3d {getattr(open3d, '__version__', '?')}")


def check_rendering() -> Check:
    """MuJoCo's offscreen rendering with the MUJOCO_GL the CLI uses (egl unless set)."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    enables = "wrist cameras (tracker estimator, sim render, vision policies)"
    fix = (
        "apt-get install libegl1 libgl1 (Mesa's EGL), or MUJOCO_GL=osmesa with libosmesa6"
        if backend == "egl"
        else f"install the {backend} GL libraries, or MUJOCO_GL=egl with libegl1"
    )
    try:
        proc = subprocess.run(
            [sys.executable, "-c", RENDER_PROBE],
            env={**os.environ, "MUJOCO_GL": backend},
            capture_output=True,
            text=True,
            timeout=RENDER_TIMEOUT_S,
        )
    except subprocess.TimeoutExpired:
        return Check(
            "rendering", enables, False, f"MUJOCO_GL={backend}: no frame in {RENDER_TIMEOUT_S:g} s", fix
        )
    if proc.returncode != 0:
        lines = (proc.stderr or proc.stdout).strip().splitlines()
        why = lines[-1] if lines else f"exit code {proc.returncode}"
        return Check("rendering", enables, False, f"MUJOCO_GL={backend}: {why}", fix)
    return Check("rendering", enables, True, f"MUJOCO_GL={backend}: an offscreen frame renders")


def check_weights() -> Check:
    """The learned detector's packaged weights and bias table (a wheel without them cannot track)."""
    from insertkit.tracker.learned import BIAS_FILE, HEAD_FILE, TRUNK_FILE, WEIGHTS_DIR

    enables = "learned keypoint detector (--estimator tracker, --plug-pose vision)"
    files = [WEIGHTS_DIR / f for f in (TRUNK_FILE, HEAD_FILE, BIAS_FILE)]
    missing = [f.name for f in files if not f.is_file()]
    if missing:
        fix = "reinstall insertkit (the wheel carries them), or `insertkit track export-keypoints`"
        return Check("detector weights", enables, False, f"{WEIGHTS_DIR}: no {', '.join(missing)}", fix)
    size = sum(f.stat().st_size for f in files) / 1e6
    return Check("detector weights", enables, True, f"{WEIGHTS_DIR} ({len(files)} files, {size:.1f} MB)")


def check_torch_cpu() -> Check:
    """What torch reports of this CPU: the kernel capability it dispatches to, and its thread count."""
    import torch

    cap = torch.backends.cpu.get_cpu_capability()
    detail = f"torch {torch.__version__}, CPU capability {cap}, {torch.get_num_threads()} threads"
    return Check("torch CPU", "every torch path (detector, RL policies)", True, detail)


def check_bf16() -> Check:
    """Whether bfloat16 runs natively (AVX512-BF16 or AMX; ``tracker/engine.py``), and the precision the
    learned detector runs in here because of it."""
    from insertkit.tracker.engine import INT8_FILE, choose_precision, cpu_summary, native_bf16
    from insertkit.tracker.learned import WEIGHTS_DIR

    native = native_bf16()
    precision, reason = choose_precision("auto", (WEIGHTS_DIR / INT8_FILE).is_file())
    detail = f"{cpu_summary()}; the detector runs in {precision} ({reason})"
    fix = "" if native else "hardware only (AVX512-BF16 or AMX); the detector's auto precision allows for it"
    return Check("bfloat16 native", "bfloat16 inference at full speed", native, detail, fix)


def check_peer(module: str, dist: str) -> Check:
    """A benchmark peer (the `bench` extra): installed or not; nothing outside benchmarks/ needs it."""
    from importlib import metadata

    enables = "benchmarks/ comparisons"
    try:
        version = metadata.version(dist)
    except metadata.PackageNotFoundError:
        return Check(module, enables, False, "not installed", 'pip install "insertkit[bench]"')
    return Check(module, enables, True, f"{dist} {version}")


def check_packaged_data() -> Check:
    """The named validation sets and configs (`insertkit datasets`) are where the index says."""
    from insertkit.resources import packaged

    items = packaged()
    missing = [r.name for r in items if not r.path.exists()]
    enables = "--set / --config by name"
    if missing:
        return Check("packaged data", enables, False, f"missing: {', '.join(missing)}", "reinstall insertkit")
    return Check("packaged data", enables, True, ", ".join(r.name for r in items))


CHECKS: tuple[Callable[[], Check], ...] = (
    check_libusb,
    check_open3d,
    check_rendering,
    check_weights,
    check_packaged_data,
    check_torch_cpu,
    check_bf16,
    lambda: check_peer("pycolmap", "pycolmap"),
    lambda: check_peer("stable-baselines3", "stable-baselines3"),
)


def run_checks() -> list[Check]:
    return [check() for check in CHECKS]


@app.callback()
def doctor(
    json_path: Annotated[Path | None, typer.Option("--json", help="Write the checks as JSON.")] = None,
) -> None:
    """List the optional parts, ok or missing, with the one-line fix for each missing one (exit 0)."""
    from insertkit.atomic import atomic_write_json

    checks = run_checks()
    out = table_console(console)
    table = Table(title="insertkit doctor")
    for col in ("part", "status", "enables", "found / fix"):
        table.add_column(col)
    for c in checks:
        status = "[green]ok[/green]" if c.ok else "[yellow]missing[/yellow]"
        found = c.detail if c.ok else f"{c.detail}\nfix: {c.fix}"
        table.add_row(escape(c.part), status, escape(c.enables), escape(found))  # fixes hold [brackets]
    out.print(table)
    missing = [c.part for c in checks if not c.ok]
    out.print(f"missing: {', '.join(missing)}" if missing else "every optional part is ready")
    if json_path is not None:
        doc = {
            "python": sys.version.split()[0],
            "platform": sys.platform,
            "checks": [{**asdict(c), "status": c.status} for c in checks],
        }
        atomic_write_json(json_path, doc)
        console.print(f"wrote {json_path}")
