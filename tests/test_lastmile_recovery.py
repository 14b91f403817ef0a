"""S1/S2 failure starts in the real workcell, and the Recovery Buffer's episode-end gate."""

import numpy as np
import pytest

from insertkit.lastmile.training.recovery import (
    RecoveryGate,
    ask_operator,
    copy_recovery,
    error_states,
    recovery_start,
)
from insertkit.lastmile.training.rollout import EpisodeResult, StepState, training_handoff
from insertkit.lastmile.training.scenarios import UnknownScenarioError, scenario_start


@pytest.fixture(scope="module")
def env():
    from insertkit.sim.env import LastMileConfig, LastMileEnv

    e = LastMileEnv(LastMileConfig(image_size=16, handoff=0.01))
    yield e
    e.close()


def _axis_angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def test_s1_starts_with_the_tip_pressed_on_the_port_face_beside_the_mouth(env):
    for i in range(2):
        start = scenario_start("s1", np.random.default_rng([0, i, 13]))
        drawn = float(np.hypot(*start.lateral))
        assert 0.001 <= drawn <= 0.003
        obs, info = env.reset(seed=i, options={"start": start})
        assert info["lateral_error_m"] == pytest.approx(drawn, abs=3e-4)  # off the axis, on the face
        assert abs(info["depth_m"]) < 3e-4 and info["insertion"] == "none"
        assert np.linalg.norm(obs["ft"][:3]) > 3.0  # hard contact (N), read by the tared sensor
        h = training_handoff(env, np.random.default_rng(0), (0.0003, 0.005))
        assert h.standoff == pytest.approx(-0.005)  # the command is pressed past the mouth plane
        # The handoff's port estimate lies on the plug's axis: off the true port by the lateral offset.
        err = np.linalg.inv(env.cell.port().world_T_port) @ h.world_T_port
        assert np.hypot(err[0, 3], err[1, 3]) == pytest.approx(drawn, abs=6e-4)


def test_s2_holds_the_plug_tilted_3_to_6_deg_and_the_estimate_does_not_know(env):
    for i in range(2):
        _, info = env.reset(
            seed=i, options={"start": scenario_start("s2", np.random.default_rng([1, i, 13]))}
        )
        cell = env.cell
        tilt = _axis_angle_deg(cell.tip_in_port()[:3, 2], np.array([0.0, 0.0, 1.0]))
        assert 2.7 <= tilt <= 6.3  # 3-6 deg beyond the nominal grasp noise (a few tenths)
        assert info["depth_m"] == pytest.approx(-0.01, abs=2e-4)  # the nominal handoff standoff
        h = training_handoff(env, np.random.default_rng(0), (0.0, 0.0))
        believed = _axis_angle_deg(h.tcp_T_tip[:3, 2], cell.tcp_T_tip_true[:3, 2])
        assert believed == pytest.approx(tilt, abs=0.5)  # the in-hand estimate misses the whole tilt
    with pytest.raises(UnknownScenarioError, match="s1"):
        scenario_start("s3", np.random.default_rng(0))


def _result(states, insertion="correct"):
    trace = [StepState(lat, depth, f, 0) for lat, depth, f in states]
    transitions = [(i,) for i in range(len(trace))]
    return EpisodeResult(
        0, "sfp", insertion, 75.0, "full", 0.0, len(trace), False, 0.0, 0.0, transitions, 0, [], trace
    )


FREE = (0.0002, -0.004, 0.1)  # on the axis, before the mouth, no force
BESIDE = (0.002, 0.0, 5.0)  # 2 mm off the axis, pressed on the face
SEATED = (0.0001, 0.006, 1.0)


def test_the_gate_copies_an_error_state_left_and_not_one_never_left():
    gate = RecoveryGate(margin=2)
    rec = _result([FREE] * 6 + [BESIDE] * 4 + [FREE] * 3 + [SEATED] * 2)
    assert error_states(rec.trace, gate).tolist() == [False] * 6 + [True] * 4 + [False] * 5
    assert recovery_start(rec, gate) == 4  # two steps before the first error state
    from insertkit.lastmile.rl.replay import FieldSpec, ReplayBuffer

    buf = ReplayBuffer({"s": FieldSpec((1,), "float32")}, 1, 50)
    rec.transitions = [({"s": np.zeros(1)}, np.zeros(1), 0.0, {"s": np.zeros(1)}, False, False)] * 15
    assert copy_recovery(rec, buf, gate) == 11 and len(buf) == 11
    stuck = _result([FREE] * 6 + [BESIDE] * 9, insertion="none")
    assert recovery_start(stuck, gate) is None  # never left the error state
    left_but_failed = _result([FREE] * 6 + [BESIDE] * 4 + [FREE] * 5, insertion="none")
    assert recovery_start(left_but_failed, gate) is None
    assert recovery_start(left_but_failed, RecoveryGate(require_success=False)) is not None
    assert recovery_start(_result([FREE] * 8 + [SEATED] * 4), gate) is None  # no error state at all
    # A jam: inside the port, pushing, no depth progress for jam_steps.
    jam = [(0.0001, 0.003, 6.0)] * 12
    assert error_states([StepState(*s, 0) for s in jam], RecoveryGate(jam_steps=10))[-1]
    # The operator's y/n decides instead of the automatic verdict (asked until it is y or n).
    answers = iter(["maybe", "y"])
    assert recovery_start(stuck, gate, ask=ask_operator(lambda prompt: next(answers))) == 4
    assert recovery_start(rec, gate, ask=ask_operator(lambda prompt: "n")) is None
