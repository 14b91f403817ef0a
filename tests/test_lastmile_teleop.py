"""Human interventions: a recorded SpaceMouse HID stream and a scripted keyboard through the real parsing
and mapping code, the deadman, the curriculum, and an operator driving the real last-mile env."""

from pathlib import Path

import numpy as np
import pytest

from insertkit.api import Handoff
from insertkit.lastmile.training.spacemouse import (
    ReplayReader,
    SpaceMouseError,
    SpaceMouseSource,
    parse_report,
    parse_report_log,
)
from insertkit.lastmile.training.teleop import (
    InterventionCurriculum,
    KeyboardSource,
    KeyEvent,
    ScriptedEvents,
    TeleopConfig,
    TeleopError,
    TeleopTakeover,
    teleop_action,
)
from insertkit.transforms import translation

FIXTURE = Path(__file__).parent / "data" / "spacemouse_reports.txt"
# TCP z (the insertion direction) along the device's down: the HID frame maps to the TCP frame unchanged.
TCP_R_DEVICE = np.diag([1.0, -1.0, -1.0])
FULL = TeleopConfig(max_action=1.0)


def test_a_recorded_spacemouse_stream_replays_to_the_bounded_tcp_actions():
    polls = parse_report_log(FIXTURE)
    assert len(polls) == 8
    src = SpaceMouseSource(ReplayReader(polls), tcp_R_device=TCP_R_DEVICE)
    actions = [teleop_action(src.poll(), FULL) for _ in polls]
    assert actions[0] is None  # no deadman: no intervention
    assert np.array_equal(actions[1], np.zeros(6))  # deadman, resting drift under the deadzone
    assert np.allclose(actions[2], [0, 0, 1, 0, 0, 0])  # pushed down at full scale: the last report counts
    assert np.allclose(actions[3], actions[2])  # no report: the deflection holds
    assert np.allclose(actions[4], [0.5, 0, 0, 0, 0, -0.5])
    assert np.allclose(actions[5], [0, 1, 0, 0, 0, 0])  # the unknown report id was skipped
    assert actions[6] is None  # released
    assert np.allclose(actions[7], [0, 0, -1, 0, 0, 0])  # the newer devices' 6-axis report
    # The default bound: half the automatic takeover's reach per step.
    src = SpaceMouseSource(ReplayReader(polls), tcp_R_device=TCP_R_DEVICE)
    bounded = [teleop_action(src.poll()) for _ in polls]
    assert np.allclose(bounded[2], [0, 0, 0.5, 0, 0, 0]) and np.abs(bounded[4]).max() == 0.5
    # With the identity mounting, device axes are right / forward / up: pushing down is -z.
    src = SpaceMouseSource(ReplayReader(polls))
    assert np.allclose([teleop_action(src.poll(), FULL) for _ in polls][2], [0, 0, -1, 0, 0, 0])


def test_malformed_reports_and_logs_name_the_problem(tmp_path):
    from insertkit.lastmile.training.spacemouse import SpaceMouseState

    with pytest.raises(SpaceMouseError, match="0x02 has 2 bytes"):
        parse_report(bytes([2, 1, 0]), SpaceMouseState(np.zeros(3), np.zeros(3)))
    bad = tmp_path / "r.txt"
    bad.write_text("0100zz\n")
    with pytest.raises(SpaceMouseError, match=r"r\.txt:1: not hex"):
        parse_report_log(bad)
    with pytest.raises(SpaceMouseError, match="rotation matrix"):
        SpaceMouseSource(lambda: b"", tcp_R_device=np.diag([1.0, 1.0, -1.0]))


def test_scripted_keyboard_maps_held_keys_with_a_deadman():
    script = {
        0: [KeyEvent("e", True)],  # push in, no deadman yet
        1: [KeyEvent("space", True)],
        2: [KeyEvent("d", True), KeyEvent("o", True)],
        3: [KeyEvent("e", False)],
        4: [KeyEvent("space", False)],
    }
    src = KeyboardSource(ScriptedEvents(script), speed=0.4)
    got = [teleop_action(src.poll()) for _ in range(5)]
    assert got[0] is None and got[4] is None
    assert np.allclose(got[1], [0, 0, 0.4, 0, 0, 0])
    assert np.allclose(got[2], [0.4, 0, 0.4, 0, 0, 0.4])
    assert np.allclose(got[3], [0.4, 0, 0, 0, 0, 0.4])
    with pytest.raises(TeleopError, match="deadman_key"):
        KeyboardSource(ScriptedEvents({}), deadman_key="e")


def test_the_curriculum_moves_from_whole_insertions_to_approach_to_none():
    cur = InterventionCurriculum(((0, "whole"), (3, "approach"), (5, "none")))
    assert [cur.phase(i) for i in range(7)] == ["whole"] * 3 + ["approach"] * 2 + ["none"] * 2
    with pytest.raises(TeleopError, match="start at episode 0"):
        InterventionCurriculum(((2, "whole"),))
    with pytest.raises(TeleopError, match="phase"):
        InterventionCurriculum(((0, "always"),))
    # "approach": the operator acts only while the estimated tip is before the mouth gate.
    handoff = Handoff(
        standoff=0.004,
        world_T_tcp=translation(0, 0, -0.004),
        world_T_port=translation(0, 0, 0.005),  # port frame: the seat at z = 0, the mouth 5 mm before it
        port_cov=np.eye(6) * 1e-8,
        tcp_T_tip=np.eye(4),
        entrance_depth=0.005,
        plug_type="sfp",
    )
    held = KeyboardSource(ScriptedEvents({0: [KeyEvent("space", True), KeyEvent("e", True)]}))
    take = TeleopTakeover(held, phase="approach")
    take.start(None, handoff)
    assert take.allowed(translation(0, 0, -0.004)) and not take.allowed(translation(0, 0, -0.0005))
    assert not TeleopTakeover(held, phase="none").allowed(np.eye(4))


def test_an_operator_drives_the_real_env_and_only_intervened_steps_go_to_the_prior():
    from insertkit.lastmile.learned import KINDS, BaseConfig, Featurizer
    from insertkit.lastmile.rl.replay import ReplayBuffer
    from insertkit.lastmile.training.prior import obs_specs, store_transitions
    from insertkit.lastmile.training.rollout import Rollout
    from insertkit.sim.env import LastMileConfig

    # Deadman held on polls 2-6 while pushing in along the TCP z (the insertion axis), released after.
    script = {2: [KeyEvent("space", True), KeyEvent("e", True)], 7: [KeyEvent("space", False)]}
    take = TeleopTakeover(KeyboardSource(ScriptedEvents(script), speed=1.0))
    rollout = Rollout(LastMileConfig(image_size=16, handoff=0.01, max_steps=12), (0.0003, 0.005))
    kind = KINDS["residual_sac"]
    feat = Featurizer(kind, BaseConfig(), residual=True)
    moved = []
    real_step = rollout.env.step

    def step(a):
        before = rollout.env.commanded_world_T_tcp
        out = real_step(a)
        moved.append(np.linalg.inv(before) @ rollout.env.commanded_world_T_tcp)
        return out

    rollout.env.step = step
    res = rollout.episode(0, lambda x: np.zeros(6), feat, seed=5, intervene_after=0, takeover=lambda: take)
    rollout.close()
    assert res.intervened_mask[:9] == [False, False, True, True, True, True, True, False, False]
    assert res.intervention_steps == 5 and res.row()["intervention_steps"] == 5 and res.intervened
    for k in range(2, 7):  # what the operator commanded is what was executed: 1 mm along TCP z per step
        assert np.allclose(moved[k][:3, 3], [0, 0, 0.001], atol=1e-9)
    online = ReplayBuffer(obs_specs(kind, None), 6, 64)
    prior = ReplayBuffer(obs_specs(kind, None), 6, 64)
    assert store_transitions(res, online, prior, intervened_to_prior=True) == 5
    assert len(online) == res.steps and len(prior) == 5
    # The stored actions are the executed ones as actor outputs: the prior's rows compose to them again.
    stored = prior.column("action")[:5]
    assert np.allclose(stored, [res.transitions[k][1] for k in range(2, 7)])
