"""The prior buffer from recorded demonstrations: every transition as a learned policy would have seen
and done it (through the same `Featurizer` as the deployed actor; images replaced by float16 trunk
features), rewards labelled from the privileged fields with the funnel potential, actions expressed as
actor outputs (for a residual policy: relative to the base descent at that step).

With `inhand_noise`, each demonstration starts from the handoff the staged pipeline would have given
(`rollout.estimated_axis`: the true grasp with an in-hand estimation error), as online episodes do, so
the base descends the estimated axis while the teacher followed the true one: a residual target then
holds the correction of that error, and `gt_pose`'s port-relative-to-estimate input says what it is.
Without it, the handoff is the truth (the error and the correction are zero).

A training run caches its prior in `prior.npz` beside `prior.json`, the inputs it was built from and
their SHA-256 (`prior_cache_key`): the demonstration folder's contents (`demo_identity`), or the recording
policy, its options and the episode count; the trunk's weights (`module_sha256`), the featurizer's
settings and the seed. `load_cached_prior` returns the cache only when every input matches."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from insertkit.api import OBSERVATION_KEYS, PLUG_TYPE_OF_INDEX, Handoff
from insertkit.atomic import atomic_write_json
from insertkit.errors import InsertkitError
from insertkit.lastmile.learned import GT_DIM, STAGE_DIM, STATE_DIM, BaseConfig, Featurizer, PolicyKind
from insertkit.lastmile.rl.checkpoint import latest_checkpoint
from insertkit.lastmile.rl.replay import FieldSpec, ReplayBuffer
from insertkit.lastmile.training.demos import DemoSet
from insertkit.lastmile.training.rewards import label_transitions
from insertkit.lastmile.training.rollout import EpisodeResult, Rollout, Takeover, estimated_axis


class PriorError(InsertkitError, ValueError):
    """A demonstration folder that cannot become a prior (names what is wrong and the fix)."""


def obs_specs(
    kind: PolicyKind, feature_shape: tuple[int, ...] | None, stage: bool = False
) -> dict[str, FieldSpec]:
    """The replay fields of a kind's inputs; `stage`: the global observer's embedding too (float16, like
    the trunk features)."""
    specs = {"state": FieldSpec((STATE_DIM,), "float32"), "plug_type": FieldSpec((), "int64")}
    if stage:
        specs["stage"] = FieldSpec((STAGE_DIM,), "float16")
    if kind.images:
        assert feature_shape is not None
        specs["features"] = FieldSpec(tuple(feature_shape), "float16")
    if kind.gt_pose:
        specs["gt"] = FieldSpec((GT_DIM,), "float32")
    return specs


def add_transitions(buffer: ReplayBuffer, transitions: list[tuple]) -> None:
    for x, a, r, x2, term, trunc in transitions:
        buffer.add(x, a, r, x2, term, trunc)


def store_transitions(
    result: EpisodeResult, online: ReplayBuffer, prior: ReplayBuffer | None, intervened_to_prior: bool
) -> int:
    """HIL-SERL's storage rule: every transition to `online`; with `intervened_to_prior`, the ones a
    takeover executed also to `prior`. Returns how many went to the prior."""
    add_transitions(online, result.transitions)
    if not intervened_to_prior or prior is None:
        return 0
    rows = [t for t, took in zip(result.transitions, result.intervened_mask, strict=True) if took]
    add_transitions(prior, rows)
    return len(rows)


def prior_from_demos(
    path: str | os.PathLike[str],
    kind: PolicyKind,
    base: BaseConfig,
    residual: bool,
    action_scale: tuple[float, float],
    features_fn: Callable[[NDArray[np.uint8]], Any] | None = None,
    feature_shape: tuple[int, ...] | None = None,
    inhand_noise: tuple[float, float] | None = None,
    seed: int = 0,
) -> ReplayBuffer:
    """Every demonstration transition as the policy would have seen and done it (module docstring);
    `inhand_noise` (m, rad sigma) and `seed`: the simulated handoff estimate of each episode."""
    demos = DemoSet(path)
    if tuple(demos.action_scale) != tuple(action_scale):
        raise PriorError(
            f"{path}: demonstrations use action scale {demos.action_scale}, training uses "
            f"{tuple(action_scale)}; record them with the same scale"
        )
    rows: list[tuple] = []
    for shard in demos.shards():
        rewards = label_transitions(
            shard["priv_tip_in_port"][shard["obs_index"]],
            shard["priv_tip_in_port"][shard["next_obs_index"]],
            shard["obs_plug_type"][shard["obs_index"]],
            [("none", "correct", "wrong")[int(v)] for v in shard["priv_insertion"]],
            shard["terminated"],
        )
        ep_of_row = {int(e): k for k, e in enumerate(shard["episode_index"])}
        for ep in np.unique(shard["episode"]):
            sel = np.flatnonzero(shard["episode"] == ep)
            sel = sel[np.argsort(shard["obs_step"][shard["obs_index"][sel]])]
            estimate = None
            if inhand_noise is not None:
                estimate = (np.random.default_rng([seed, int(ep), 17]), inhand_noise)
            rows += _demo_episode_rows(
                shard,
                sel,
                ep_of_row[int(ep)],
                rewards,
                kind,
                base,
                residual,
                features_fn,
                demos.action_scale,
                estimate,
            )
    if not rows:
        raise PriorError(f"{path}: the demonstration folder holds no transitions")
    buffer = ReplayBuffer(obs_specs(kind, feature_shape), 6, len(rows))
    add_transitions(buffer, rows)
    return buffer


def _demo_episode_rows(
    shard: Mapping[str, NDArray],
    sel: NDArray[np.int64],
    k: int,
    rewards: NDArray[np.float32],
    kind: PolicyKind,
    base: BaseConfig,
    residual: bool,
    features_fn: Callable[[NDArray[np.uint8]], Any] | None,
    action_scale: tuple[float, float],
    estimate: tuple[np.random.Generator, tuple[float, float]] | None = None,
) -> list[tuple]:
    """One demonstration episode's transitions (rows `sel`, in order) through a fresh Featurizer, from the
    true handoff or, with `estimate` (rng, in-hand noise), from a simulated estimate of it."""
    first = shard["obs_index"][sel[0]]
    world_T_port = shard["episode_world_T_port"][k]
    standoff = float(max(shard["priv_standoff"][first], 0.0))
    entrance_depth = float(shard["episode_entrance_depth"][k])
    world_T_tcp = shard["cmd_world_T_tcp"][first]
    tcp_T_tip, world_T_port_est, cov = shard["episode_tcp_T_tip"][k], world_T_port, np.eye(6)
    if estimate is not None:
        tcp_T_tip, world_T_port_est, cov = estimated_axis(
            world_T_tcp, tcp_T_tip, standoff, entrance_depth, *estimate
        )
    handoff = Handoff(
        standoff=standoff,
        world_T_tcp=world_T_tcp,
        world_T_port=world_T_port_est,
        port_cov=cov,
        tcp_T_tip=tcp_T_tip,
        entrance_depth=entrance_depth,
        plug_type=PLUG_TYPE_OF_INDEX[int(shard["obs_plug_type"][first])],
        action_scale=action_scale,
    )
    feat = Featurizer(kind, base, residual)
    feat.reset(handoff)

    def inputs(i: int) -> dict[str, Any]:
        o = {f: shard[f"obs_{f}"][i] for f in OBSERVATION_KEYS}
        feats = features_fn(o["images"]) if kind.images and features_fn is not None else None
        return feat.inputs(o, world_T_port=world_T_port, features=feats)

    rows = []
    x = inputs(first)
    for r in sel:
        a = feat.to_actor_action(shard["action"][r])
        feat.advance(shard["action"][r])
        x2 = inputs(shard["next_obs_index"][r])
        rows.append((x, a, float(rewards[r]), x2, bool(shard["terminated"][r]), bool(shard["truncated"][r])))
        x = x2
    return rows


def recorded_prior(
    rollout: Rollout,
    featurizer: Featurizer,
    takeover: Callable[[], Takeover],
    episodes: int,
    seed: int,
    specs: Mapping[str, FieldSpec],
    name: str = "the prior policy",
    progress: Callable[[int, int], None] = lambda episodes, transitions: None,
) -> ReplayBuffer:
    """A prior of `episodes` seated episodes of `takeover()` (called `name` in errors) acting from the
    first step of fresh handoffs (episode seeds from `seed`), as actor outputs; at most 4x as many are
    tried. The privileged expert rarely fails; `search` fails some, and only seats are kept."""
    rows: list[tuple] = []
    seated = tried = 0
    while seated < episodes and tried < 4 * episodes:
        res = rollout.episode(tried, lambda x: np.zeros(6), featurizer, seed, 0, takeover=takeover)
        tried += 1
        if res.insertion == "correct":
            rows += res.transitions
            seated += 1
            progress(seated, len(rows))
    if not rows:
        raise PriorError(f"{name} seated none of {tried} episodes; check the env settings")
    buffer = ReplayBuffer(dict(specs), 6, len(rows))
    add_transitions(buffer, rows)
    return buffer


# --- the cache -----------------------------------------------------------------------------------------
PRIOR_FILE = "prior.npz"
PRIOR_KEY_FILE = "prior.json"
PRIOR_CACHE_VERSION = 1  # bump when the way a prior is built changes: older caches are then rebuilt


def _hash_file(h: Any, path: Path) -> None:
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def demo_identity(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The identity of a demonstration folder: the SHA-256 of its manifest and every shard it lists (the
    contents, not the path or the times: a copy is the same folder, a re-recording is not)."""
    demos = DemoSet(path)
    h = hashlib.sha256()
    _hash_file(h, demos.root / "manifest.json")
    for entry in demos.manifest["shards"]:
        h.update(str(entry["file"]).encode())
        _hash_file(h, demos.root / entry["file"])
    return {"sha256": h.hexdigest(), "shards": len(demos.manifest["shards"]), "transitions": len(demos)}


def module_sha256(module: Any) -> str:
    """SHA-256 of a torch module's structure (its repr) and weights (names, dtypes, shapes, bytes)."""
    import torch

    h = hashlib.sha256(repr(module).encode())
    for name, t in sorted(module.state_dict().items()):
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}".encode())
        # Bytes through a uint8 view: numpy has no bfloat16.
        h.update(t.detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _canonical(inputs: Mapping[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(dict(inputs), sort_keys=True, default=str))


def prior_inputs(
    config: Any,
    prior: str | os.PathLike[str] | None,
    feature_shape: tuple[int, ...] | None,
    trunk: Any,
    stage_sha256: str | None = None,
) -> dict[str, Any]:
    """Everything the prior of `config` (a `TrainConfig`) is built from: its cache key (`prior.json`).
    `stage_sha256`: the stage model whose embeddings it holds (`--global-model`)."""
    c = config
    common: dict[str, Any] = {
        "version": PRIOR_CACHE_VERSION,
        "policy": c.policy,
        "residual": c.is_residual,
        "base": dataclasses.asdict(c.base),
        "action_scale": list(c.env_config().action_scale),
        "image_size": c.image_size,
        "feature_shape": list(feature_shape) if feature_shape else None,
        "trunk_sha256": module_sha256(trunk) if c.kind.images and trunk is not None else None,
        "seed": c.seed,
    }
    if stage_sha256 is not None:  # a key of its own only then: the caches of runs without it stay valid
        common["stage_model_sha256"] = stage_sha256
    if prior is not None:
        noise = list(c.inhand_noise) if c.prior_estimate else None
        return {**common, "source": "demos", "demos": demo_identity(prior), "inhand_noise": noise}
    return {
        **common,
        "source": "recorded",
        "prior_policy": c.prior_policy,
        "prior_options": dict(c.prior_options),
        "episodes": c.expert_prior,
        "env": dataclasses.asdict(c.env_config()),
        "inhand_noise": list(c.inhand_noise),
    }


def prior_cache_key(inputs: Mapping[str, Any]) -> str:
    """SHA-256 of the prior's inputs (JSON with sorted keys; non-JSON values by their str)."""
    return hashlib.sha256(json.dumps(_canonical(inputs), sort_keys=True).encode()).hexdigest()


def load_cached_prior(
    directory: str | os.PathLike[str], inputs: Mapping[str, Any]
) -> tuple[ReplayBuffer | None, list[str]]:
    """(the cached prior, []) when `directory` holds one built from exactly `inputs`; else (None, the
    names of the inputs that differ: empty when there is no cache or it has no key)."""
    root = Path(directory)
    npz, key_file = root / PRIOR_FILE, root / PRIOR_KEY_FILE
    if not npz.is_file() or not key_file.is_file():
        return None, []
    stored = json.loads(key_file.read_text())
    if stored.get("key") == prior_cache_key(inputs):
        return ReplayBuffer.load(npz), []
    mine, theirs = _canonical(inputs), dict(stored.get("inputs", {}))
    changed = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
    return None, changed or ["key"]


def save_cached_prior(
    directory: str | os.PathLike[str], buffer: ReplayBuffer, inputs: Mapping[str, Any]
) -> None:
    """Write the prior and then its key (an interrupted write leaves no key, so it is rebuilt)."""
    root = Path(directory)
    (root / PRIOR_KEY_FILE).unlink(missing_ok=True)
    buffer.save(root / PRIOR_FILE)
    atomic_write_json(root / PRIOR_KEY_FILE, {"key": prior_cache_key(inputs), "inputs": _canonical(inputs)})


def cached_prior(
    logdir: str | os.PathLike[str],
    inputs: Mapping[str, Any],
    build: Callable[[], ReplayBuffer],
    progress: Callable[[str, dict[str, Any]], None],
) -> ReplayBuffer:
    """The prior `logdir` caches for exactly `inputs`, or `build()`'s, then cached there.

    A cache from other inputs is rebuilt, never reused (the `prior_stale` event names what differs),
    except beside a run's checkpoints: resuming a run on another prior would mix two runs, so that is
    an error naming the fix. `progress("prior", ...)` reports a build's size and time."""
    root = Path(logdir)
    cached, changed = load_cached_prior(root, inputs)
    if cached is not None:
        return cached
    if changed and latest_checkpoint(root / "checkpoints") is not None:
        raise PriorError(
            f"{root} holds a run trained on another prior ({', '.join(changed)} differ); resume it "
            "with the same --prior/--expert-prior inputs and trunk, or use a fresh --logdir"
        )
    if changed:
        progress("prior_stale", {"changed": changed, "key": prior_cache_key(inputs)})
    t0 = time.perf_counter()
    buf = build()
    save_cached_prior(root, buf, inputs)
    progress("prior", {"transitions": len(buf), "seconds": time.perf_counter() - t0})
    return buf


def episode_ids_of(buffer: ReplayBuffer) -> NDArray[np.int64]:
    """Episode index per prior row, from the start-relative pose resetting to zero (rows are in order)."""
    rel = buffer.column("obs/state")[:, 6:12]
    starts = np.flatnonzero(np.all(np.abs(rel) < 1e-6, axis=1))
    ids = np.zeros(len(buffer), np.int64)
    ids[starts] = 1
    return np.cumsum(ids)


__all__ = [
    "PRIOR_CACHE_VERSION",
    "PriorError",
    "add_transitions",
    "cached_prior",
    "demo_identity",
    "episode_ids_of",
    "load_cached_prior",
    "module_sha256",
    "obs_specs",
    "prior_cache_key",
    "prior_from_demos",
    "prior_inputs",
    "recorded_prior",
    "save_cached_prior",
    "store_transitions",
]
