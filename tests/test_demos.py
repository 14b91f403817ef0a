"""Demonstrations: a recorded set round-trips through sharded .npz and the manifest without pickle, cut
relative to the mouth, with actions that rebuild the commanded targets; a rerun resumes, and a folder
recorded with other settings is refused."""

import json

import numpy as np
import pytest

from insertkit.board.config import random_trial
from insertkit.geometry_ctrl.teacher import PrivilegedTeacher
from insertkit.lastmile.training.demos import (
    FIELDS,
    MANIFEST,
    DemoConfig,
    DemoFormatError,
    DemoSet,
    read_manifest,
    record_demos,
)
from insertkit.tools.cli import main
from insertkit.transforms import make_T, so3_exp

HANDOFF = 0.01


def _trials(n=2):
    rng = np.random.default_rng(12)
    return [random_trial(rng, ("sfp", "sc")[i % 2], name=f"trial_{i + 1}") for i in range(n)]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    cfg = DemoConfig(handoff=HANDOFF, image_size=16, episodes_per_shard=1)
    manifest = record_demos(_trials(), out, PrivilegedTeacher, seed=30, config=cfg)
    return out, cfg, manifest


def test_manifest_and_shards(recorded):
    out, _cfg, manifest = recorded
    assert manifest["complete"] and len(manifest["shards"]) == 2 and len(manifest["episodes"]) == 2
    assert [e["plug_type"] for e in manifest["episodes"]] == ["sfp", "sc"]
    assert all(e["success"] for e in manifest["episodes"])
    on_disk = json.loads((out / MANIFEST).read_text())
    assert on_disk == json.loads(json.dumps(manifest))
    assert set(on_disk["fields"]) == set(FIELDS)
    for shard in manifest["shards"]:
        with np.load(out / shard["file"], allow_pickle=False) as z:  # no object arrays anywhere
            assert set(z.files) == set(FIELDS)
            for name in z.files:
                assert z[name].dtype == np.dtype(FIELDS[name]["dtype"]), name


def test_round_trip_observations_actions_and_privileged_state(recorded):
    out, _cfg, manifest = recorded
    demos = DemoSet(out)
    assert len(demos) == sum(e["transitions"] for e in manifest["episodes"]) > 20
    lin, rot = demos.action_scale
    for k, (batch, raw) in enumerate(zip(demos.transitions(), demos.shards(), strict=True)):
        obs, nxt = batch["obs"], batch["next_obs"]
        n = len(batch["action"])
        assert obs["images"].shape == (n, 3, 16, 16, 3) and obs["images"].dtype == np.uint8
        assert (
            obs["ft"].shape == (n, 6) and obs["tcp_pose"].shape == (n, 7) and obs["tcp_vel"].shape == (n, 6)
        )
        assert np.all(obs["plug_type"] == (0 if manifest["episodes"][k]["plug_type"] == "sfp" else 1))
        assert np.array_equal(nxt["tcp_pose"][:-1], obs["tcp_pose"][1:])  # consecutive steps
        # Actions are the TCP-frame deltas between consecutive commanded targets.
        cmd = raw["cmd_world_T_tcp"]
        a_raw = batch["action_raw"]
        for i in range(n):
            step = make_T(so3_exp(a_raw[i, 3:]), a_raw[i, :3])
            assert np.allclose(cmd[raw["obs_index"][i]] @ step, cmd[raw["next_obs_index"][i]], atol=1e-9)
        assert np.allclose(batch["action"], a_raw / np.array([lin] * 3 + [rot] * 3), atol=1e-5)
        # Cut relative to the mouth: the first kept observation is just inside the handoff standoff.
        st = batch["priv"]["standoff"]
        assert st[0] <= HANDOFF and st[0] > HANDOFF - 0.003
        assert manifest["episodes"][k]["first_step"] > 0
        # The episode ends with the insertion event on its last transition.
        assert batch["terminated"][-1] and batch["terminated"].sum() == 1 and not batch["truncated"].any()
        assert batch["priv"]["insertion"][-1] == 1
        assert batch["priv"]["next_standoff"][-1] < -0.9 * raw["episode_entrance_depth"][0]


def test_rerun_resumes_and_other_settings_are_refused(recorded, tmp_path):
    out, cfg, manifest = recorded
    again = record_demos(_trials(), out, PrivilegedTeacher, seed=30, config=cfg)
    assert again == json.loads(json.dumps(manifest))  # nothing re-recorded
    with pytest.raises(DemoFormatError, match="other settings"):
        record_demos(_trials(), out, PrivilegedTeacher, seed=31, config=cfg)
    (tmp_path / MANIFEST).write_text(json.dumps({"format": "something-else", "version": 1}))
    with pytest.raises(DemoFormatError, match="insertkit-demos"):
        read_manifest(tmp_path)


def test_cli_demos_record(tmp_path):
    out = tmp_path / "d"
    main(["demos", "record", "--n", "1", "--out", str(out), "--image-size", "16", "--handoff", "0.02"])
    m = read_manifest(out)
    assert m["settings"]["policy"] == "teacher" and m["settings"]["config"]["handoff"] == 0.02
    assert len(m["episodes"]) == 1 and DemoSet(out).episodes[0]["success"]
