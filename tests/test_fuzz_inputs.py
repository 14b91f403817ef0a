"""Property-based fuzzing of every file and option a user hands insertkit (issue 14): trial configs, capture
sets, calibration files and the episode verb's options. Whatever the input, the result is either a
clean load or the project's own bad-input error: one line of bounded length, in bounded time, and (for
the CLI) exit code 2 with nothing written.

Each input is a valid one with one field replaced by an arbitrary value (a 500-digit number, NaN, a
string, a nested list, None, ...), or its text cut or garbled at an arbitrary byte. The runs are
derandomized (the same cases every run), keep no example database and write nothing into the checkout. More cases: `INSERTKIT_FUZZ_EXAMPLES=2000 python -m pytest tests/test_fuzz_inputs.py`.
"""

import copy
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.configuration import set_hypothesis_home_dir

from insertkit.board.config import load_trials, parse_trials
from insertkit.board.exceptions import InsertkitConfigError
from insertkit.calib.camera import CameraModel
from insertkit.calib.captureset import FORMAT as CAPTURE_FORMAT
from insertkit.calib.captureset import load_capture_set
from insertkit.calib.errors import CalibrationError
from insertkit.calib.io import Calibration, CameraCovariance, calibration_to_dict, load_calibration
from insertkit.tools.cli import main
from tests.conftest import SAMPLE_CONFIG

# Hypothesis keeps caches and failure patches under .hypothesis/ of the working directory: here, a
# temporary folder, so a run writes nothing into the checkout.
set_hypothesis_home_dir(tempfile.mkdtemp(prefix="insertkit-hypothesis-"))
SCALE = int(os.environ.get("INSERTKIT_FUZZ_EXAMPLES", "0")) or None
MAX_MESSAGE = 700  # characters of an error message, at most
MAX_SECONDS = 5.0  # per case (they take milliseconds; a 2-core machine shared with others is slow)


def fuzz_settings(n: int):
    return settings(
        max_examples=SCALE or n,
        deadline=None,  # timed by the tests themselves, with a bound that a loaded machine meets
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
        # Shrinking a failure to its smallest case is for a bigger run (INSERTKIT_FUZZ_EXAMPLES): it
        # would make a failing default run, and the expected failures, slow.
        phases=list(Phase) if SCALE else [Phase.explicit, Phase.generate],
    )


# --- values and mutations --------------------------------------------------------------------------
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.integers(min_value=10**300, max_value=10**500),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=40),
    st.text(min_size=2000, max_size=3000, alphabet="xyz"),
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=12,
)


def paths(doc: Any, prefix: tuple = ()) -> list[tuple]:
    """Every position in a loaded document (mapping keys and list indices), the root excluded."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        out.extend(paths(v, (*prefix, k)))
    return out


def replaced(doc: Any, path: tuple, value: Any) -> Any:
    new = copy.deepcopy(doc)
    node = new
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return new


def garbled(data: bytes, cut: int, junk: bytes) -> bytes:
    """The text cut at `cut`, with `junk` in its place after it (a truncated or corrupted file)."""
    return data[: cut % (len(data) + 1)] + junk


def dump(doc: Any) -> str:
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml: the pure-Python one is 10x slower
    return yaml.dump(doc, Dumper=dumper, sort_keys=False, allow_unicode=True)


def clean_or_refused(load, expected: type[BaseException]) -> None:
    """`load()` succeeds or raises `expected`, with a bounded one-line message, within MAX_SECONDS."""
    t0 = time.perf_counter()
    try:
        load()
    except expected as exc:
        message = str(exc)
        assert "\n" not in message and len(message) <= MAX_MESSAGE, (len(message), message[:300])
    assert time.perf_counter() - t0 < MAX_SECONDS


# --- trial configs ---------------------------------------------------------------------------------
SAMPLE_TEXT = SAMPLE_CONFIG.read_text()
SAMPLE_DOC = yaml.safe_load(SAMPLE_TEXT)
SAMPLE_PATHS = paths(SAMPLE_DOC)


@fuzz_settings(80)
@given(path=st.sampled_from(SAMPLE_PATHS), value=values)
def test_trial_config_with_any_field_replaced(path, value):
    clean_or_refused(lambda: parse_trials(dump(replaced(SAMPLE_DOC, path, value))), InsertkitConfigError)


@fuzz_settings(60)
@given(cut=st.integers(min_value=0), junk=st.binary(max_size=40))
def test_trial_config_cut_or_garbled(cut, junk, tmp_path):
    config = tmp_path / "trials.yaml"
    config.write_bytes(garbled(SAMPLE_TEXT.encode(), cut, junk))
    clean_or_refused(lambda: load_trials(config), InsertkitConfigError)


# --- capture sets ----------------------------------------------------------------------------------
CAPTURE = {
    "format": CAPTURE_FORMAT,
    "target": {
        "type": "charuco",
        "squares_x": 12,
        "squares_y": 9,
        "square_length": 0.02,
        "marker_length": 0.015,
        "dictionary": "DICT_4X4_100",
        "legacy_pattern": False,
    },
    "cameras": {"left": {"width": 115, "height": 102}, "center": {"width": 115, "height": 102}},
}
POSES = {
    "poses": [
        {
            "id": f"{i:04d}",
            "base_T_tcp": {"xyz": [-0.44, 0.26, 0.35 + 0.01 * i], "quat_wxyz": [0.2, 0.95, 0.24, 0.02]},
        }
        for i in range(3)
    ]
}


def _capture_set(root: Path, capture: Any, poses: Any) -> Path:
    """A capture-set folder: capture.yaml, poses.yaml and an (empty) image per camera and pose id; the
    loader reads only which images exist."""
    root.mkdir(exist_ok=True)
    (root / "capture.yaml").write_bytes(capture if isinstance(capture, bytes) else dump(capture).encode())
    (root / "poses.yaml").write_text(dump(poses))
    for cam in CAPTURE["cameras"]:
        (root / "images" / cam).mkdir(parents=True, exist_ok=True)
        for entry in POSES["poses"]:
            (root / "images" / cam / f"{entry['id']}.png").touch()
    return root


def test_the_capture_set_template_loads(tmp_path):
    cs = load_capture_set(_capture_set(tmp_path / "set", CAPTURE, POSES))
    assert cs.cameras == ("left", "center") and len(cs.views) == 3


@fuzz_settings(100)
@given(which=st.sampled_from(["capture", "poses"]), data=st.data())
def test_capture_set_with_any_field_replaced(which, data, tmp_path):
    doc = CAPTURE if which == "capture" else POSES
    path = data.draw(st.sampled_from(paths(doc)))
    value = data.draw(values)
    capture, poses = (
        (replaced(doc, path, value), POSES) if which == "capture" else (CAPTURE, replaced(doc, path, value))
    )
    root = _capture_set(tmp_path / "set", capture, poses)
    clean_or_refused(lambda: load_capture_set(root), CalibrationError)


@fuzz_settings(40)
@given(cut=st.integers(min_value=0), junk=st.binary(max_size=40))
def test_capture_yaml_cut_or_garbled(cut, junk, tmp_path):
    root = _capture_set(tmp_path / "set", garbled(dump(CAPTURE).encode(), cut, junk), POSES)
    clean_or_refused(lambda: load_capture_set(root), CalibrationError)


# --- calibration files -----------------------------------------------------------------------------
def _calibration_doc() -> dict:
    cams = {
        n: CameraModel(n, 1152, 1024, 1100.0, 1100.0, 576.0, 512.0, tool_T_cam=np.eye(4))
        for n in ("left", "center", "right")
    }
    cov = {n: CameraCovariance(np.eye(14) * 1e-6) for n in cams}
    return calibration_to_dict(Calibration(cams, cov, rms_px=dict.fromkeys(cams, 0.3)))


CALIBRATION = _calibration_doc()


def test_the_calibration_template_loads(tmp_path):
    path = tmp_path / "cell.yaml"
    path.write_text(dump(CALIBRATION))
    assert sorted(load_calibration(path).cameras) == ["center", "left", "right"]


@fuzz_settings(100)
@given(data=st.data())
def test_calibration_with_any_field_replaced(data, tmp_path):
    path = data.draw(st.sampled_from(paths(CALIBRATION)))
    file = tmp_path / "cell.yaml"
    file.write_text(dump(replaced(CALIBRATION, path, data.draw(values))))
    clean_or_refused(lambda: load_calibration(file), CalibrationError)


@fuzz_settings(40)
@given(cut=st.integers(min_value=0), junk=st.binary(min_size=1, max_size=40))
def test_calibration_cut_or_garbled(cut, junk, tmp_path):
    file = tmp_path / "cell.yaml"
    file.write_bytes(garbled(dump(CALIBRATION).encode(), cut, junk))
    clean_or_refused(lambda: load_calibration(file), CalibrationError)


# --- the episode verb's options --------------------------------------------------------------------
OPTIONS = (
    "--handoff",
    "--time-cap",
    "--port-noise-mm",
    "--port-noise-deg",
    "--trial-timeout",
    "--workers",
    "--trials",
    "--seed",
    "--plug",
    "--plug-pose",
    "--tracker-detector",
    "--inject",
    "--lastmile-option",
    "--policy-path",
)
option_values = st.one_of(
    st.text(max_size=30),
    st.sampled_from(["nan", "inf", "-inf", "-1", "0", "1e400", "9" * 400, "-0", "1e-400", "ft_nan@", "@1"]),
    st.integers().map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)


@fuzz_settings(30)
@given(option=st.sampled_from(OPTIONS), value=option_values)
def test_episode_options(option, value, tmp_path_factory, capsys):
    """Any value of any option: exit 2 and one line (a valid value passes, then the --json place, a path
    under a file, is refused before any trial runs), nothing written."""
    tmp = tmp_path_factory.mktemp("fuzz")
    blocker = tmp / "file"
    blocker.write_text("")
    argv = ["episode", "--policy", "search", "--estimator", "truth", "--plug-pose", "truth", "--trials", "1"]
    argv += ["--json", str(blocker / "r.json"), f"{option}={value}"]
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2, err
    assert len(lines) == 1 and lines[0].startswith("insertkit: error: ") and len(lines[0]) <= MAX_MESSAGE, err
    assert time.perf_counter() - t0 < MAX_SECONDS
    assert [p.name for p in tmp.iterdir()] == ["file"] and blocker.read_text() == ""
