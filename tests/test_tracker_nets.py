"""The keypoint network: head conventions (targets -> decode round trip), the int8 weight files, and
training's checkpoint/resume; and, with the committed weights, the learned detector on a rendered view."""

import json

import numpy as np
import pytest
import torch

from insertkit.tracker.keypoints import catalog
from insertkit.tracker.nets import (
    KeypointNet,
    ResNet18GN,
    decode,
    dequantize_state,
    load_trunk,
    quantize_state,
    save_trunk,
)
from insertkit.tracker.synth.dataset import Sample, read_shard, write_shard
from insertkit.tracker.train import TrainConfig, build_targets, subcrop, train

N = len(catalog())


def _logit(p):
    p = p.clamp(1e-6, 1 - 1e-6)
    return torch.log(p / (1 - p))


def test_targets_decode_back_to_the_labelled_subpixel_positions():
    s = Sample(
        np.zeros((64, 64, 3), np.uint8),
        np.array([3, 3, 17], np.int16),
        np.array([[10.3, 20.7], [45.9, 40.1], [31.25, 8.6]], np.float32),
    )
    heat, off, _ = build_targets([s], N, 64, 1.0)
    # the offsets are trained on the peak's 3 x 3 neighbourhood, so the neighbours' votes agree too
    for refine in ("peak", "vote3"):
        got = decode(_logit(heat), off, threshold=0.5, refine=refine)[0]
        assert len(got) == 3
        for t, (u, v) in zip(s.types, s.uv, strict=True):
            best = min((abs(u - gu) + abs(v - gv), gt) for gt, gu, gv, _ in got if gt == t)
            assert best[0] < 1e-4 and best[1] == t


def test_vote3_decode_is_the_probability_weighted_mean_of_the_neighbours_votes():
    heat = torch.full((1, 1, 6, 6), -10.0)
    off = torch.zeros((1, 1, 2, 6, 6))
    heat[0, 0, 0, 0], heat[0, 0, 0, 1] = 3.0, 0.0  # a corner peak: only 4 cells of its 3 x 3 are in the map
    off[0, 0, 0, 0, 1] = -0.5  # the right neighbour votes half a cell left of its own centre
    ((t, u, v, score),) = decode(heat, off, threshold=0.5, refine="vote3")[0]
    p0, p1, e = (torch.sigmoid(torch.tensor(x)).item() for x in (3.0, 0.0, -10.0))
    # votes (cell centre + offset, x stride, pixel centres at integers): (0,0) 1.5, (0,1) 3.5, (1,0) 1.5,
    # (1,1) 5.5 in u; rows 0 and 1 give 1.5 and 5.5 in v
    want_u = (p0 * 1.5 + p1 * 3.5 + e * 1.5 + e * 5.5) / (p0 + p1 + 2 * e)
    want_v = (p0 * 1.5 + p1 * 1.5 + 2 * e * 5.5) / (p0 + p1 + 2 * e)
    assert t == 0 and abs(score - p0) < 1e-6
    assert abs(u - want_u) < 1e-4 and abs(v - want_v) < 1e-4
    assert decode(heat, off, threshold=0.5)[0][0][1:3] == (1.5, 1.5)  # "peak": the peak cell's own offset
    with pytest.raises(ValueError, match="refine"):
        decode(heat, off, refine="soft")


def test_subcrop_moves_labels_with_the_window():
    s = Sample(
        np.arange(128 * 128 * 3, dtype=np.uint8).reshape(128, 128, 3),
        np.array([1, 2], np.int16),
        np.array([[5.0, 5.0], [100.0, 60.0]], np.float32),
    )
    out = subcrop([s], 80, np.random.default_rng(0))[0]
    assert out.image.shape == (80, 80, 3)
    for t, uv in zip(out.types, out.uv, strict=True):
        orig = s.uv[list(s.types).index(t)]
        x0, y0 = orig - uv
        assert np.array_equal(out.image, s.image[int(y0) : int(y0) + 80, int(x0) : int(x0) + 80])


def test_int8_weights_round_trip_and_the_trunk_file_is_commit_sized(tmp_path):
    torch.manual_seed(0)
    net = KeypointNet(N)
    state = net.state_dict()
    back = dequantize_state(quantize_state(state))
    for k, v in state.items():
        if v.ndim >= 2:  # per output channel: half a step of 1/127 of its max, plus the fp16 scale
            rowmax = v.reshape(v.shape[0], -1).abs().amax(1)
            err = (back[k] - v).reshape(v.shape[0], -1).abs().amax(1)
            assert torch.all(err <= rowmax * (0.5 / 127 + 1e-3) + 1e-8), k
    save_trunk(net, tmp_path / "trunk.pt")
    assert (tmp_path / "trunk.pt").stat().st_size < 13e6
    trunk = load_trunk(tmp_path / "trunk.pt")
    assert isinstance(trunk, ResNet18GN)
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        a, b = net.trunk.eval()(x)[-1], trunk.eval()(x)[-1]
    assert a.shape == (1, 512, 2, 2) and torch.allclose(a, b, atol=0.05 * a.abs().max() + 1e-3)


def test_training_checkpoints_and_resumes(tmp_path):
    rng = np.random.default_rng(0)
    data = tmp_path / "data"
    data.mkdir()
    for k in range(3):
        samples = [
            Sample(
                rng.integers(0, 255, (96, 96, 3), dtype=np.uint8),
                np.array([0, 5], np.int16),
                rng.uniform(5, 40, (2, 2)).astype(np.float32),
            )
            for _ in range(4)
        ]
        write_shard(data / f"shard_{k:05d}.npz", samples)
    assert len(read_shard(data / "shard_00000.npz")) == 4
    cfg = TrainConfig(
        steps=2, batch=2, checkpoint_every=1, validate_every=2, val_shards=1, train_crop=32, warmup=1
    )
    run = tmp_path / "run"
    train(data, run, cfg, resume=True)
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 2
    train(data, run, TrainConfig(**{**cfg.__dict__, "steps": 3}), resume=True)
    assert torch.load(run / "last.pt", weights_only=False)["step"] == 3
    steps = [json.loads(line)["step"] for line in (run / "log.jsonl").read_text().splitlines()]
    assert steps == [1, 2, 3]
