"""The tracker's structure holds at run time: its core and its training load no simulator, and the rail
pitches association tries come from the CAD."""

import json
import subprocess
import sys

import numpy as np

from insertkit.board.cad import NIC_RAIL_Y, SC_RAIL_Y
from insertkit.tracker.association import RAIL_PITCHES
from insertkit.tracker.association.rails import rail_pitch
from insertkit.tracker.shards import Sample, read_shard, write_shard

PROBE = """
import json, sys
import insertkit.tracker.tracker, insertkit.tracker.train, insertkit.tracker.learned, insertkit.tracker.icp
print(json.dumps(sorted(m for m in sys.modules if m == "mujoco" or m.startswith(("insertkit.sim", "insertkit.tracker.synth")))))
"""


def test_tracker_core_and_training_import_no_simulator():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == []


def test_rail_pitches_are_the_cads():
    assert RAIL_PITCHES == (0.040, 0.041)
    # moving a rail in the CAD moves the pitch association tries
    assert rail_pitch(np.array(NIC_RAIL_Y) * 1.5) == 0.060
    assert rail_pitch(SC_RAIL_Y) == 0.041


def test_unequal_rails_are_refused():
    try:
        rail_pitch((0.0, 0.04, 0.09))
    except ValueError as exc:
        assert "not equally spaced" in str(exc)
    else:
        raise AssertionError("unequal rails accepted")


def test_a_shard_round_trips_without_the_renderer(tmp_path):
    rng = np.random.default_rng(0)
    samples = [
        Sample(
            rng.integers(0, 255, (8, 8, 3), np.uint8),
            np.array([1, 2], np.int16),
            rng.random((2, 2), np.float32),
        )
        for _ in range(3)
    ]
    write_shard(tmp_path / "shard_00000.npz", samples)
    back = read_shard(tmp_path / "shard_00000.npz")
    assert len(back) == 3
    for a, b in zip(samples, back, strict=True):
        assert (
            np.array_equal(a.image, b.image)
            and np.array_equal(a.types, b.types)
            and np.array_equal(a.uv, b.uv)
        )
