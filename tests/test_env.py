import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from insertkit.board.config import random_trial
from insertkit.geometry_ctrl.teacher import PrivilegedTeacher
from insertkit.sim.env import (
    ENV_ID,
    LastMileConfig,
    LastMileEnv,
    funnel_potential,
    handoff_tcp_target,
    register_envs,
)
from insertkit.sim.workcell import SimulationUnstableError
from insertkit.transforms import inv, so3_log, translation

OBS_KEYS = {"images", "ft", "tcp_pose", "tcp_vel", "plug_type"}
PRIVILEGED_INFO = ("tip_in_port", "insertion", "lateral_error_m", "depth_m", "offlimit_contacts")


def small_config(**kw) -> LastMileConfig:
    return LastMileConfig(**{"image_size": 32, "max_steps": 20, "plug_type": "sfp", **kw})


@pytest.fixture(scope="module")
def env():
    e = LastMileEnv(small_config())
    yield e
    e.close()


def test_check_env_passes():
    e = LastMileEnv(small_config(max_steps=5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(e.unwrapped, skip_render_check=True)
    e.close()


def test_make_registered_id_and_render():
    register_envs()  # idempotent: a second registration must not raise
    e = gym.make(ENV_ID, image_size=32, max_steps=3, plug_type="sc", render_mode="rgb_array")
    obs, _ = e.reset(seed=0)
    assert e.observation_space.contains(obs)
    assert obs["plug_type"] == 1
    frame = e.render()
    assert frame.shape == (32, 32, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame, obs["images"][1])
    e.close()


def test_observations_hold_no_privileged_state(env):
    obs, info = env.reset(seed=1)
    assert set(obs) == OBS_KEYS
    assert set(env.observation_space.spaces) == OBS_KEYS
    assert env.observation_space.contains(obs)
    assert obs["images"].shape == (3, 32, 32, 3)
    for key in PRIVILEGED_INFO:
        assert key in info
    assert np.asarray(info["tip_in_port"]).shape == (4, 4)
    assert info["insertion"] == "none" and info["offlimit_contacts"] == 0
    obs, _, _, _, info = env.step(np.zeros(6, np.float32))
    assert set(obs) == OBS_KEYS and env.observation_space.contains(obs)
    assert all(key in info for key in PRIVILEGED_INFO)


def test_reset_places_tip_at_the_handoff(env):
    obs, info = env.reset(seed=2)
    cell = env._cell
    # The trial is the one np.random.default_rng(seed) draws first.
    assert cell.trial == random_trial(np.random.default_rng(2), "sfp")
    # Standoff along the axis, lateral error at the handoff-noise scale (0.5 mm sigma).
    assert info["depth_m"] == pytest.approx(-0.04, abs=5e-4)
    assert info["lateral_error_m"] < 3e-3
    # Same pose as the privileged teacher's goal; the measured TCP is where the env holds it.
    lateral = info["handoff_lateral_m"]
    np.testing.assert_allclose(
        handoff_tcp_target(cell, 0.04, lateral),
        PrivilegedTeacher().tcp_goal(cell, -0.04, lateral),
        atol=1e-12,
    )
    np.testing.assert_allclose(obs["tcp_pose"][:3], env._target[:3, 3], atol=1e-3)
    assert np.linalg.norm(obs["tcp_vel"][:3]) < 0.01


def test_same_seed_and_actions_are_deterministic():
    actions = np.random.default_rng(0).uniform(-1, 1, (4, 6)).astype(np.float32)
    runs = []
    for _ in range(2):
        e = LastMileEnv(small_config())
        obs, _ = e.reset(seed=5)
        run = [obs]
        for a in actions:
            obs, r, term, trunc, _ = e.step(a)
            run.append((obs, r, term, trunc))
        runs.append(run)
        e.close()
    np.testing.assert_array_equal(runs[0][0]["images"], runs[1][0]["images"])
    for (o0, r0, *d0), (o1, r1, *d1) in zip(runs[0][1:], runs[1][1:], strict=True):
        assert r0 == r1 and d0 == d1
        for k in OBS_KEYS:
            np.testing.assert_array_equal(o0[k], o1[k])


def privileged_descent_action(e: LastMileEnv, depth: float, correction: np.ndarray) -> np.ndarray:
    """The action that moves the commanded target to the teacher's pose on the port axis (test-only)."""
    goal = PrivilegedTeacher().tcp_goal(e._cell, depth, correction)
    delta = inv(e._target) @ goal
    lin, rot = e.config.action_scale
    return np.clip(np.concatenate([delta[:3, 3] / lin, so3_log(delta[:3, :3]) / rot]), -1, 1).astype(
        np.float32
    )


def test_scripted_descent_along_port_axis_inserts_sfp():
    e = LastMileEnv(small_config(max_steps=150, handoff=0.04))
    _, info = e.reset(seed=3)
    E = e._cell.entrance_depth()
    depth, correction, total, term, trunc = -0.04, np.zeros(2), 0.0, False, False
    while not (term or trunc):
        depth = min(E + 0.003, depth + 0.002)  # 2 mm per step, pressing 3 mm past the port bottom
        correction = np.clip(correction - 0.15 * info["tip_in_port"][:2, 3], -0.005, 0.005)
        _, reward, term, trunc, info = e.step(privileged_descent_action(e, depth, correction))
        total += reward
    e.close()
    assert term and not trunc
    assert info["insertion"] == "correct"
    assert info["depth_m"] > E - 1e-3
    assert total > 75.0


def test_ft_nan_is_reported_and_the_episode_goes_on(env):
    obs, info = env.reset(seed=4, options={"inject_ft_nan": True})
    assert info["sensor_fault"] == "ft_nan"
    np.testing.assert_array_equal(obs["ft"], np.zeros(6, np.float32))
    for _ in range(3):
        obs, reward, term, trunc, info = env.step(np.zeros(6, np.float32))
        assert info["sensor_fault"] == "ft_nan" and np.isfinite(reward)
        np.testing.assert_array_equal(obs["ft"], np.zeros(6, np.float32))
        assert not (term or trunc)
    _, info = env.reset(seed=4)
    assert "sensor_fault" not in info


def test_unstable_simulation_truncates_with_reason(env, monkeypatch):
    env.reset(seed=6)

    def explode(*args, **kwargs):
        raise SimulationUnstableError("MuJoCo warning ['BADQACC'] at t=0.1 s")

    monkeypatch.setattr(env._cell, "move", explode)
    obs, _, term, trunc, info = env.step(np.zeros(6, np.float32))
    assert trunc and not term
    assert "BADQACC" in info["aborted"]
    assert env.observation_space.contains(obs)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(6, np.float32))


def test_truncates_at_max_steps_and_trial_option():
    e = LastMileEnv(small_config(max_steps=2, plug_type=None))
    trial = random_trial(np.random.default_rng(9), "sc")
    obs, _ = e.reset(seed=0, options={"trial": trial})
    assert e._cell.trial is trial and obs["plug_type"] == 1
    assert e.step(np.zeros(6))[3] is False
    assert e.step(np.zeros(6))[3] is True
    with pytest.raises(ValueError, match="unknown reset option"):
        e.reset(options={"trail": trial})
    e.close()


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="plug_type"):
        LastMileConfig(plug_type="usb")
    with pytest.raises(TypeError, match="unknown LastMileConfig field"):
        LastMileEnv(image_sz=32)


def tip(x: float, y: float, depth: float, E: float) -> np.ndarray:
    return translation(x, y, depth - E)


@pytest.mark.parametrize("E", [0.0458, 0.01564])
def test_funnel_potential_shape(E):
    for depth in (-0.04, -0.01, 0.0, 0.5 * E, E):
        on = funnel_potential(tip(0, 0, depth, E), E)
        assert on > funnel_potential(tip(0.002, 0, depth, E), E)
        assert on > funnel_potential(tip(0, -0.006, depth, E), E)
    depths = np.linspace(-0.05, E, 40)
    on_axis = [funnel_potential(tip(0, 0, d, E), E) for d in depths]
    assert np.all(np.diff(on_axis) > 0)
    # Off the axis, descending into the funnel's throat lowers Phi, and pushing on past the mouth earns
    # under 1 % of what the same push earns on the axis: the funnel gate is closed.
    off = [funnel_potential(tip(0.004, 0, d, E), E) for d in (-0.02, 0.0, E)]
    assert off[1] < off[0]
    assert off[2] - off[1] < 0.01 * (on_axis[-1] - funnel_potential(tip(0, 0, 0.0, E), E))
