"""The labelled episode recorder: last-mile episodes of a few recipes (a finish and a start), each step's
deploy-time inputs as frozen trunk features and its privileged labels, one shard per episode.

Per step (the reset observation is step 0): the tared F/T, the three wrist views' trunk features
(`WRIST_TRUNK`, float16 like the replay buffers; every `wrist_every`-th step and the last), and, privileged (`priv_` fields, training labels only):
the true tip pose in the port frame, its stage (`stages.stage_label`) and whether the tip is at the seat.
Every `global_every`-th step (and the last), the global observer's 224 px view (`calib.global_camera`: the whole
side view of `calib.global_camera.SIDE_CAMERA`, or with `global_zoom` a crop around the TCP of a larger render)
as trunk features (`GLOBAL_TRUNK`, float32). Per episode: the recipe, its seed and the privileged outcome
(the simulator's insertion event in the target port).

Recipes pair a last-mile plugin with a start (`scenarios.py`): `search` from the nominal handoff seats
most of the time; from the S1 / S2 failure starts, and `geometric` (no correction) from them, it mostly
does not, so failures exist. Episode i runs recipe `recipes[i % len(recipes)]` with the episode seeds of
`Rollout.episode(i, seed=seed)`: the same seed gives the same set, and a rerun resumes after the last
whole shard (the manifest is rewritten atomically after each one).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from numpy.typing import NDArray

from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.calib.global_camera import GlobalView, render_global
from insertkit.errors import InsertkitError
from insertkit.lastmile.learned import KINDS, BaseConfig, Featurizer
from insertkit.lastmile.training.classify.trunks import GLOBAL_TRUNK, WRIST_TRUNK, FrameFeatures
from insertkit.lastmile.training.rollout import EpisodeResult, Rollout, plugin_takeover
from insertkit.lastmile.training.stages import STAGES, StageConfig, stage_label
from insertkit.sim.env import LastMileConfig, LastMileEnv

FORMAT = "insertkit.classifier-episodes"
VERSION = 1
MANIFEST = "manifest.json"
# recipe name -> (last-mile plugin, start scenario or None for the nominal handoff)
RECIPES: dict[str, tuple[str, str | None]] = {
    "search": ("search", None),
    "search_s1": ("search", "s1"),
    "search_s2": ("search", "s2"),
    "geometric_s1": ("geometric", "s1"),
    "geometric_s2": ("geometric", "s2"),
}
DEFAULT_RECIPES = ("search", "geometric_s1", "search_s2", "geometric_s2", "search", "search_s1")


class ClassifierDataError(InsertkitError, ValueError):
    """A recorded classifier set that is missing, of another format, or unfit for a fit (names the fix)."""


@dataclass(frozen=True)
class RecordConfig:
    episodes: int = 200
    seed: int = 0
    recipes: tuple[str, ...] = DEFAULT_RECIPES
    handoff: float = 0.04  # m
    max_steps: int = 160  # 8 s per episode
    wrist_size: int = WRIST_TRUNK.image_size  # px, the wrist views (the env's image size)
    global_size: int = GLOBAL_TRUNK.image_size  # px, the global view
    global_zoom: int = 1  # > 1: the global view rendered this much larger, cropped around the TCP
    global_every: int = 6  # steps between global views (the trunk at 224 px is the costly part)
    wrist_every: int = 2  # steps between wrist views' features (F/T is kept at every step)
    seat_tolerance: float = 0.002  # m: the tip within this of the seat (on the axis) counts as at the seat
    inhand_noise: tuple[float, float] = (0.0003, 0.005)  # m, rad: the handoff's in-hand estimate error
    stages: StageConfig = StageConfig()

    def __post_init__(self) -> None:
        unknown = [r for r in self.recipes if r not in RECIPES]
        if not self.recipes or unknown:
            raise ClassifierDataError(
                f"RecordConfig.recipes {list(self.recipes)}: unknown {unknown}; use some of {sorted(RECIPES)}"
            )
        for name in ("episodes", "max_steps", "global_every", "wrist_every", "global_zoom"):
            if int(getattr(self, name)) < 1:
                raise ClassifierDataError(f"RecordConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.wrist_size != WRIST_TRUNK.image_size or self.global_size != GLOBAL_TRUNK.image_size:
            raise ClassifierDataError(
                f"RecordConfig.wrist_size / global_size must be {WRIST_TRUNK.image_size} / "
                f"{GLOBAL_TRUNK.image_size} px (the sizes the cached trunk features are defined at)"
            )

    def to_json(self) -> dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self)))


def at_seat(tip_in_port: NDArray[np.float64], tolerance: float) -> bool:
    """The true tip within `tolerance` of the seat along the axis and laterally (privileged)."""
    T = np.asarray(tip_in_port, float)
    return bool(T[2, 3] >= -tolerance and np.hypot(T[0, 3], T[1, 3]) < tolerance)


class _FrameTap:
    """Stands in for the rollout's env: passes everything through and keeps each observation's wrist
    views, F/T and privileged tip pose, and the global view every `every`-th step."""

    def __init__(self, env: LastMileEnv, view: GlobalView, every: int) -> None:
        self.env, self.view, self.every = env, view, int(every)
        self.frames: list[dict[str, Any]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def _keep(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> None:
        k = len(self.frames)
        cell = self.env.cell
        assert cell is not None  # observations come after reset()
        frame = {
            "wrist": np.asarray(obs["images"], np.uint8).copy(),
            "ft": np.nan_to_num(np.asarray(obs["ft"], np.float32)),
            "tip_in_port": np.asarray(info["tip_in_port"], float).copy(),
            "entrance_depth": float(cell.entrance_depth()),
            "insertion": info["insertion"],
            "plug_type": int(obs["plug_type"]),
            "global": self._global(obs) if k % self.every == 0 else None,
        }
        self.frames.append(frame)

    def _global(self, obs: Mapping[str, Any]) -> NDArray[np.uint8]:
        assert self.env.cell is not None  # observations come after reset()
        return render_global(self.env.cell, obs["tcp_pose"], self.view)

    def reset(self, **kwargs: Any):
        self.frames = []
        obs, info = self.env.reset(**kwargs)
        self._keep(obs, info)
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._keep(obs, info)
        if (terminated or truncated) and self.frames[-1]["global"] is None:  # the final view, always
            self.frames[-1]["global"] = self._global(obs)
        return obs, reward, terminated, truncated, info


def _npz_writer(arrays: Mapping[str, Any]) -> Callable[[BinaryIO], None]:
    return lambda f: np.savez_compressed(f, **arrays)


def episode_arrays(
    frames: list[dict[str, Any]],
    wrist: Callable[[NDArray[np.uint8]], NDArray[np.float32]],
    global_: Callable[[NDArray[np.uint8]], NDArray[np.float32]],
    config: RecordConfig,
) -> dict[str, NDArray]:
    """One episode's shard arrays from its tapped frames (features in batches of 32)."""

    def batched(
        fn: Callable[[NDArray[np.uint8]], NDArray[np.float32]], images: NDArray[np.uint8]
    ) -> NDArray[np.float32]:
        return np.concatenate([fn(images[i : i + 32]) for i in range(0, len(images), 32)])

    tips = np.stack([f["tip_in_port"] for f in frames])
    E = frames[0]["entrance_depth"]
    g_idx = np.array([k for k, f in enumerate(frames) if f["global"] is not None], np.int64)
    last = len(frames) - 1
    w_idx = np.array([k for k in range(len(frames)) if k % config.wrist_every == 0 or k == last], np.int64)
    return {
        "ft": np.stack([f["ft"] for f in frames]).astype(np.float32),
        "plug_type": np.int64(frames[0]["plug_type"]),
        "wrist_step": w_idx,
        "wrist_features": batched(wrist, np.stack([frames[k]["wrist"] for k in w_idx])).astype(np.float16),
        "global_step": g_idx,
        "global_features": batched(global_, np.stack([frames[k]["global"][None] for k in g_idx])),
        "priv_tip_in_port": tips,
        "priv_stage": np.array([STAGES.index(stage_label(T, E, config.stages)) for T in tips], np.int64),
        "priv_at_seat": np.array([at_seat(T, config.seat_tolerance) for T in tips]),
        "priv_seated": np.bool_(frames[-1]["insertion"] == "correct"),
    }


def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    p = Path(path)
    p = p / MANIFEST if p.is_dir() else p
    if not p.is_file():
        raise ClassifierDataError(
            f"{p}: no classifier episode manifest; record with `insertkit classify record`"
        )
    manifest = json.loads(p.read_text())
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise ClassifierDataError(
            f"{p}: format {manifest.get('format')!r} version {manifest.get('version')!r}; this insertkit "
            f"reads {FORMAT!r} version {VERSION} (record again with `insertkit classify record`)"
        )
    return manifest


def record_episodes(
    out: str | os.PathLike[str],
    config: RecordConfig,
    wrist: FrameFeatures | None = None,
    global_: FrameFeatures | None = None,
    progress: Callable[[dict[str, Any]], None] = lambda row: None,
) -> dict[str, Any]:
    """Record episodes 0 .. config.episodes - 1 into `out` (module docstring), resuming after the shards
    the manifest already lists; returns the manifest."""
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    wrist = wrist or FrameFeatures(WRIST_TRUNK, 3)
    global_ = global_ or FrameFeatures(GLOBAL_TRUNK, 1)
    fresh: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "config": config.to_json(),
        "wrist_trunk": {**dataclasses.asdict(wrist.spec), "sha256": wrist.sha256(), "shape": wrist.shape},
        "global_trunk": {
            **dataclasses.asdict(global_.spec),
            "sha256": global_.sha256(),
            "shape": global_.shape,
        },
        "stages": list(STAGES),
        "episodes": [],
    }
    manifest = fresh
    if (root / MANIFEST).is_file():
        manifest = read_manifest(root)
        # settings added since a set was recorded read as their defaults (what it was recorded with)
        theirs = {**RecordConfig().to_json(), **manifest["config"]}
        theirs = {k: v for k, v in theirs.items() if k != "episodes"}
        mine = {k: v for k, v in fresh["config"].items() if k != "episodes"}
        if theirs != mine or manifest["wrist_trunk"] != json.loads(json.dumps(fresh["wrist_trunk"])):
            raise ClassifierDataError(
                f"{root} holds episodes recorded with other settings or trunk; resume with the same "
                "options (only --episodes may grow) or use a fresh --out"
            )
        manifest["config"]["episodes"] = config.episodes
    done = len(manifest["episodes"])
    if done >= config.episodes:
        return manifest
    runner = RecipeRunner(config)
    tap = _FrameTap(
        runner.rollout.env, GlobalView(config.global_size, config.global_zoom), config.global_every
    )
    # A stand-in passing LastMileEnv's interface through (__getattr__), not a subclass.
    runner.rollout.env = tap  # type: ignore[assignment]
    try:
        for i in range(done, config.episodes):
            recipe, res = runner.episode(i)
            arrays = episode_arrays(tap.frames, wrist, global_, config)
            name = f"episode-{i:06d}.npz"
            atomic_write(root / name, _npz_writer(arrays))
            row = {
                "file": name,
                "index": i,
                "recipe": recipe,
                "plug_type": res.plug_type,
                "insertion": res.insertion,
                "seated": bool(arrays["priv_seated"]),
                "steps": len(tap.frames) - 1,
                "global_frames": len(arrays["global_step"]),
            }
            manifest["episodes"].append(row)
            atomic_write_json(root / MANIFEST, manifest)
            progress(row)
    finally:
        runner.close()
    return manifest


class RecipeRunner:
    """Episodes of a config's recipes: episode i runs `recipes[i % len(recipes)]` from
    `Rollout.episode(i, seed=config.seed)`; `rollout.env` may be replaced by a stand-in (a tap, a detector)."""

    def __init__(self, config: RecordConfig) -> None:
        self.config = config
        self.rollout = Rollout(
            LastMileConfig(image_size=config.wrist_size, handoff=config.handoff, max_steps=config.max_steps),
            config.inhand_noise,
        )
        # Recipes act through a non-residual featurizer: a plugin's action is executed as it asked (the
        # box still bounds it), none of it is cut to a residual's range.
        self.feat = Featurizer(KINDS["residual_sac"], BaseConfig(), residual=False)
        self.takeovers = {name: plugin_takeover(RECIPES[name][0]) for name in set(config.recipes)}

    def episode(self, i: int) -> tuple[str, EpisodeResult]:
        c = self.config
        recipe = c.recipes[i % len(c.recipes)]
        res = self.rollout.episode(
            i,
            lambda x: np.zeros(6),
            self.feat,
            c.seed,
            intervene_after=0,
            record=False,
            takeover=self.takeovers[recipe],
            scenario=RECIPES[recipe][1],
        )
        return recipe, res

    def close(self) -> None:
        self.rollout.close()


class EpisodeSet:
    """A recorded classifier set; shards load with `np.load(allow_pickle=False)`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.root = Path(path)
        self.manifest = read_manifest(self.root)
        self.episodes: list[dict[str, Any]] = self.manifest["episodes"]
        if not self.episodes:
            raise ClassifierDataError(f"{self.root}: the set holds no episodes yet; record some first")

    def __len__(self) -> int:
        return len(self.episodes)

    def episode(self, k: int) -> dict[str, NDArray]:
        with np.load(self.root / self.episodes[k]["file"], allow_pickle=False) as z:
            return {name: z[name] for name in z.files}


def split_episodes(
    n: int, validation_fraction: float, seed: int
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(train, validation) episode indices: a seeded permutation of whole episodes, never of frames, so
    no frame of a validation episode (nor its near-duplicate neighbours) is trained on."""
    if n < 2 or not 0.0 < validation_fraction < 1.0:
        raise ClassifierDataError(
            f"an episode split needs >= 2 episodes and a validation fraction in (0, 1); got {n} and "
            f"{validation_fraction} (record more episodes)"
        )
    order = np.random.default_rng([seed, 23]).permutation(n)
    n_val = min(n - 1, max(1, round(n * validation_fraction)))
    return np.sort(order[n_val:]), np.sort(order[:n_val])


__all__ = [
    "DEFAULT_RECIPES",
    "RECIPES",
    "ClassifierDataError",
    "EpisodeSet",
    "RecipeRunner",
    "RecordConfig",
    "at_seat",
    "episode_arrays",
    "read_manifest",
    "record_episodes",
    "split_episodes",
]
