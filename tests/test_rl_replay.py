"""Replay buffers (dtypes, ring, atomic npz round trip) and exact symmetric, stratified sampling."""

import numpy as np
import pytest

from insertkit.lastmile.rl.replay import FieldSpec, ReplayBuffer, ReplayFormatError, specs_from_space
from insertkit.lastmile.rl.samplers import EmptyBufferError, SamplerConfig, SymmetricSampler, split_counts

SPECS = {
    "images": FieldSpec((3, 8, 8, 3), "uint8"),
    "features": FieldSpec((3, 4, 2, 2), "float16"),
    "ft": FieldSpec((6,), "float32"),
    "plug_type": FieldSpec((), "int64"),
}


def _obs(rng, n, plug):
    return {
        "images": rng.integers(0, 256, (n, 3, 8, 8, 3), dtype=np.uint8),
        "features": rng.standard_normal((n, 3, 4, 2, 2)).astype(np.float16),
        "ft": rng.standard_normal((n, 6)).astype(np.float32),
        "plug_type": np.asarray(plug, np.int64).reshape(n) if np.ndim(plug) else np.full(n, plug, np.int64),
    }


def _fill(buf, rng, n, plug):
    obs = _obs(rng, n, plug)
    nxt = _obs(rng, n, obs["plug_type"])
    buf.add_batch(obs, rng.uniform(-1, 1, (n, 6)), rng.standard_normal(n), nxt, rng.random(n) < 0.1)
    return obs


def test_buffer_keeps_dtypes_and_overwrites_oldest_when_full():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(SPECS, 6, capacity=10)
    obs = _fill(buf, rng, 7, 0)
    b = buf.gather(np.array([[0, 6]]))
    assert b["obs"]["images"].dtype == np.uint8 and b["obs"]["images"].shape == (1, 2, 3, 8, 8, 3)
    assert b["obs"]["features"].dtype == np.float16 and b["action"].dtype == np.float32
    assert np.array_equal(b["obs"]["images"][0, 1], obs["images"][6])
    newer = _fill(buf, rng, 5, 1)  # 12 rows into 10: rows 0 and 1 now hold the last two
    assert len(buf) == 10
    assert np.array_equal(buf.gather(np.array([0, 1]))["obs"]["ft"], newer["ft"][3:])
    assert np.array_equal(buf.gather(np.array([6]))["obs"]["ft"][0], obs["ft"][6])
    with pytest.raises(IndexError):
        buf.gather(np.array([10]))
    one = {k: v[0] for k, v in _obs(rng, 1, 0).items()}
    with pytest.raises(ReplayFormatError, match=r"obs\['ft'\] must have shape"):
        buf.add({**one, "ft": np.zeros(5)}, np.zeros(6), 0.0, one, False)
    with pytest.raises(ReplayFormatError, match="lacks key"):
        buf.add({"ft": np.zeros(6)}, np.zeros(6), 0.0, one, False)
    with pytest.raises(ReplayFormatError, match="action must be finite"):
        buf.add(one, np.full(6, np.nan), 0.0, one, False)


def test_single_add_and_specs_from_the_env_space():
    from insertkit.sim.env import LastMileEnv

    specs = specs_from_space(LastMileEnv(image_size=16).observation_space)
    assert specs["images"] == FieldSpec((3, 16, 16, 3), "uint8") and specs["plug_type"] == FieldSpec(
        (), "int64"
    )
    buf = ReplayBuffer(specs, 6, 4)
    obs = {k: np.zeros(v.shape, v.dtype) for k, v in specs.items()}
    buf.add(obs, np.zeros(6), 1.5, obs, True)
    assert len(buf) == 1 and buf.column("reward")[0] == 1.5 and buf.column("terminated")[0]


def test_save_load_round_trip_is_exact_and_atomic(tmp_path):
    rng = np.random.default_rng(1)
    buf = ReplayBuffer(SPECS, 6, capacity=9)
    _fill(buf, rng, 13, rng.integers(0, 2, 13))
    path = buf.save(tmp_path / "online.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["online.npz"]  # no temporary file left
    with np.load(path, allow_pickle=False) as z:  # plain arrays, no pickled objects
        assert "obs/images" in z.files and z["obs/images"].dtype == np.uint8
    back = ReplayBuffer.load(path)
    idx = np.arange(9)
    for k, v in buf.gather(idx).items():
        if isinstance(v, dict):
            for kk in v:
                assert (
                    np.array_equal(back.gather(idx)[k][kk], v[kk])
                    and back.gather(idx)[k][kk].dtype == v[kk].dtype
                )
        else:
            assert np.array_equal(back.gather(idx)[k], v)
    # The ring position survived: the same new rows land in the same places.
    state = rng.bit_generator.state
    _fill(buf, rng, 4, 0)
    rng.bit_generator.state = state
    _fill(back, rng, 4, 0)
    for key in ("obs/ft", "obs/plug_type", "action", "reward", "terminated", "next_obs/images"):
        assert np.array_equal(buf.column(key), back.column(key))
    with pytest.raises(ReplayFormatError, match="does not exist"):
        ReplayBuffer.load(tmp_path / "missing.npz")


def test_split_counts_is_exact():
    assert split_counts(128, [1, 1]) == [64, 64]
    assert split_counts(127, [1, 1]) == [64, 63]
    assert split_counts(10, [3, 1]) == [8, 2]  # 7.5 / 2.5: the first remainder tie wins
    assert sum(split_counts(255, [0.2, 0.3, 0.5])) == 255
    assert split_counts(5, [0, 1]) == [0, 5]


def _buffers(rng, n_sfp=900, n_sc=100, n_online=300):
    prior = ReplayBuffer(SPECS, 6, n_sfp + n_sc)
    _fill(prior, rng, n_sfp, 0)  # skewed toward SFP, as the seed's demonstrations are
    _fill(prior, rng, n_sc, 1)
    online = ReplayBuffer(SPECS, 6, 1000)
    _fill(online, rng, n_online, rng.integers(0, 2, n_online))
    return prior, online


def test_each_batch_is_exactly_half_prior_with_equal_plug_types():
    rng = np.random.default_rng(2)
    prior, online = _buffers(rng)
    sampler = SymmetricSampler(prior, online, SamplerConfig(batch_size=256), seed=0)
    batch = sampler.sample(8)
    assert batch["action"].shape == (8, 256, 6) and batch["obs"]["images"].shape == (8, 256, 3, 8, 8, 3)
    for g in range(8):
        src = batch["source"][g]
        assert (src == 0).sum() == 128 and (src == 1).sum() == 128
        plug = batch["obs"]["plug_type"][g][src == 0]
        assert (plug == 0).sum() == 64 and (plug == 1).sum() == 64
    pidx, oidx, _ = sampler.sample_indices(50)
    assert pidx.max() < len(prior) and oidx.max() < len(online)
    sc_rows = np.unique(pidx[:, 64:])
    assert np.all(prior.column("obs/plug_type")[sc_rows] == 1) and sc_rows.size > 90  # covers the SC stratum
    # Weighted strata and odd sizes stay exact.
    cfg = SamplerConfig(batch_size=100, prior_fraction=0.3, strata_weights=(2.0, 1.0))
    b = SymmetricSampler(prior, online, cfg, seed=1).sample(3)
    for g in range(3):
        plug = b["obs"]["plug_type"][g][b["source"][g] == 0]
        assert (plug == 0).sum() == 20 and (plug == 1).sum() == 10 and (b["source"][g] == 1).sum() == 70


def test_sampler_errors_and_state_round_trip():
    rng = np.random.default_rng(3)
    prior, online = _buffers(rng, n_sc=0)
    with pytest.raises(EmptyBufferError, match=r"obs\['plug_type'\] == 1"):
        SymmetricSampler(prior, online, SamplerConfig(), seed=0).sample()
    empty = ReplayBuffer(SPECS, 6, 10)
    with pytest.raises(EmptyBufferError, match="online buffer is empty"):
        SymmetricSampler(prior, empty, SamplerConfig(stratify_key=None), seed=0).sample()
    only_prior = SymmetricSampler(prior, None, SamplerConfig(prior_fraction=1.0, stratify_key=None), seed=0)
    assert (only_prior.sample(2)["source"] == 0).all()
    prior, online = _buffers(rng)
    a = SymmetricSampler(prior, online, SamplerConfig(), seed=7)
    a.sample(3)
    b = SymmetricSampler(prior, online, SamplerConfig(), seed=123)
    b.load_state_dict(a.state_dict())
    assert all(np.array_equal(x, y) for x, y in zip(a.sample_indices(4), b.sample_indices(4), strict=True))


@pytest.mark.parametrize(("batch", "expected"), [(10, (4, 4, 2)), (256, (102, 103, 51)), (50, (20, 20, 10))])
def test_demo_rl_recovery_is_exactly_4_4_2_with_the_plug_strata_kept(batch, expected):
    rng = np.random.default_rng(3)
    prior, online = _buffers(rng)
    recovery = ReplayBuffer(SPECS, 6, 100)
    _fill(recovery, rng, 40, np.r_[np.zeros(35), np.ones(5)])
    cfg = SamplerConfig(batch_size=batch, prior_fraction=0.4, recovery_fraction=0.2)
    assert cfg.counts() == (expected[0], expected[1], expected[2])
    s = SymmetricSampler(prior, online, cfg, seed=4, recovery=recovery)
    b = s.sample(6)
    p_idx, o_idx, r_idx = s.sample_indices(6)
    assert p_idx.shape[1] == expected[0] and o_idx.shape[1] == expected[1] and r_idx.shape[1] == expected[2]
    assert r_idx.max() < len(recovery)
    half = expected[0] // 2
    for g in range(6):
        src = b["source"][g]
        assert [(src == k).sum() for k in (0, 1, 2)] == list(expected)
        plug = b["obs"]["plug_type"][g][src == 0]  # 900 SFP vs 100 SC demos, still an exact split
        assert (plug == 0).sum() == expected[0] - half and (plug == 1).sum() == half
    assert s.sizes()["recovery_size"] == 40


def test_an_empty_recovery_buffer_lends_its_share_to_online_and_none_draws_as_before():
    rng = np.random.default_rng(5)
    prior, online = _buffers(rng)
    empty = ReplayBuffer(SPECS, 6, 10)
    s = SymmetricSampler(
        prior, online, SamplerConfig(batch_size=10, prior_fraction=0.4, recovery_fraction=0.2), 1, empty
    )
    src = s.sample(2)["source"]
    assert [(src[0] == k).sum() for k in (0, 1, 2)] == [4, 6, 0]
    # Without recovery the draws are the two-buffer sampler's, bit for bit.
    a = SymmetricSampler(prior, online, SamplerConfig(batch_size=12), 9)
    b = SymmetricSampler(prior, online, SamplerConfig(batch_size=12), 9, ReplayBuffer(SPECS, 6, 4))
    assert all(np.array_equal(x, y) for x, y in zip(a.sample_indices(3), b.sample_indices(3), strict=True))
    with pytest.raises(ValueError, match="recovery_fraction"):
        SamplerConfig(prior_fraction=0.5, recovery_fraction=0.6)
