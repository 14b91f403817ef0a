"""Optional system parts on a bare machine: the open3d tests skip with the reason where open3d cannot
import, fail instead under INSERTKIT_REQUIRE_OPTIONAL=1 (as .ci/run sets it), and `insertkit doctor` says
what is missing and how to fix it, exiting 0. open3d is made unimportable for real in a child process
(tests/block_open3d.py), so these hold on a machine that has libusb too."""

import json
import os
import subprocess
import sys

from tests.conftest import REPO, REQUIRE_OPTIONAL

# The suite's open3d tests: the ICP diagnose test and the docs example of `track diagnose --icp`.
SELECT = ["tests/test_tracker_icp.py", "tests/test_docs.py", "-k", "diagnose_icp or (doc_example and icp)"]


def _pytest(*, require: bool) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != REQUIRE_OPTIONAL}
    if require:
        env[REQUIRE_OPTIONAL] = "1"
    cmd = [sys.executable, "-m", "pytest", "-p", "tests.block_open3d", "-q", "-rs", "-p", "no:cacheprovider"]
    return subprocess.run(cmd + SELECT, cwd=REPO, env=env, capture_output=True, text=True, timeout=600)


def test_open3d_tests_skip_with_the_reason_when_it_cannot_import():
    proc = _pytest(require=False)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out
    assert "2 skipped" in out and "passed" not in out and "failed" not in out, out
    assert "requires_open3d: open3d cannot be imported (libusb-1.0.so.0" in out, out
    assert "fix: apt-get install libusb-1.0-0" in out, out


def test_under_require_optional_a_missing_part_fails_instead():
    proc = _pytest(require=True)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "2 errors" in out and "skipped" not in out, out
    assert f"{REQUIRE_OPTIONAL}=1 forbids skipping it" in out, out


def test_doctor_names_what_is_missing_and_the_fix(tmp_path):
    out = tmp_path / "doctor.json"
    code = (
        "import tests.block_open3d; from insertkit.tools.cli import main; "
        f"main(['doctor', '--json', {str(out)!r}])"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    checks = {c["part"]: c for c in json.loads(out.read_text())["checks"]}
    assert {"libusb-1.0", "open3d", "rendering", "detector weights", "torch CPU", "bfloat16 native"} <= set(
        checks
    )
    assert {"pycolmap", "stable-baselines3", "packaged data"} <= set(checks)
    o3d = checks["open3d"]
    assert o3d["status"] == "missing" and "libusb-1.0.so.0" in o3d["detail"]
    assert o3d["fix"].startswith("apt-get install libusb-1.0-0")
    for c in checks.values():  # every missing part says how to enable it
        assert c["status"] in ("ok", "missing") and (c["ok"] or c["fix"]), c
    # the suite renders and tracks on this machine, so these are present wherever it runs
    assert checks["rendering"]["ok"] and checks["detector weights"]["ok"] and checks["packaged data"]["ok"]
    assert "CPU capability" in checks["torch CPU"]["detail"]
    assert "missing: " in proc.stdout and "open3d" in proc.stdout.split("missing: ")[-1]
