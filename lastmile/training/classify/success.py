"""The learned success classifier, the reward a real cell has: from the three wrist views (frozen trunk
features, `WRIST_TRUNK`) and the tared F/T of the last `ft_window` steps (and the plug type), whether
the plug is seated. Positives are the recorded frames of seated episodes with the tip at the seat;
everything else is negative (failed episodes' frames, a tip at the seat without the event included).

It replaces the simulator's insertion event in training (`SuccessRewardEnv`: the bonus when it says
seated, the episode then ends: the policy's own "done") and is measured against that event on held-out
episodes (`evaluate_success`). It reads deploy inputs only: `SuccessDetector.update` takes the
observation's `images`, `ft` and `plug_type` and nothing else."""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from insertkit.api import LastMileAction, parse_action
from insertkit.lastmile.learned import FT_SCALE
from insertkit.lastmile.training.classify.heads import (
    FitConfig,
    Head,
    fit_head,
    load_model,
    precision_recall,
    predict_proba,
    save_model,
)
from insertkit.lastmile.training.classify.record import (
    ClassifierDataError,
    EpisodeSet,
    RecipeRunner,
    RecordConfig,
    at_seat,
    split_episodes,
)
from insertkit.lastmile.training.classify.trunks import WRIST_TRUNK, FrameFeatures
from insertkit.lastmile.training.rewards import terminal_bonus

KIND = "success"
DEPLOY_KEYS = ("images", "ft", "plug_type")  # all the classifier reads of an observation


@dataclass(frozen=True)
class SuccessFitConfig:
    validation_fraction: float = 0.25
    ft_window: int = 4  # steps of F/T history
    threshold: float = 0.5  # probability of "seated" above which a frame says seated
    confirm: int = 2  # consecutive seated frames before the verdict (one noisy frame is not a seat)
    # A positive frame: the true tip at most `seat_depth` short of the seat and `seat_lateral` off the axis,
    # in an episode the simulator scored seated. Tighter than the recorder's 2 mm flag: a plug jammed 1.7 mm
    # short in a tilted grasp must be a negative (the recorded tip pose gives any tolerance at fit time).
    seat_depth: float = 0.0005  # m
    seat_lateral: float = 0.002  # m (an SC plug seats up to 0.5 mm off the axis in its clearance)
    fit: FitConfig = FitConfig(epochs=40)


def inputs_of(wrist_features: NDArray, ft_window: NDArray[np.float32], plug_type: int) -> NDArray[np.float32]:
    """One frame's input row: wrist features flattened, the F/T window scaled to unit size, plug one-hot."""
    ft = (np.asarray(ft_window, np.float32) / np.asarray(FT_SCALE, np.float32)).reshape(-1)
    return np.concatenate(
        [np.asarray(wrist_features, np.float32).reshape(-1), ft, np.eye(2, dtype=np.float32)[int(plug_type)]]
    )


def ft_windows(ft: NDArray[np.float32], steps: NDArray[np.int64], window: int) -> NDArray[np.float32]:
    """(len(steps), window, 6): the F/T of each step and the `window - 1` before it (the first repeated)."""
    idx = np.clip(np.asarray(steps)[:, None] - np.arange(window - 1, -1, -1)[None, :], 0, None)
    return np.asarray(ft, np.float32)[idx]


def seated_label(tip_in_port: NDArray[np.float64], depth: float, lateral: float) -> NDArray[np.bool_]:
    """(T,) the true tips (T, 4, 4) within `depth` of the seat along the axis and `lateral` off it."""
    T = np.asarray(tip_in_port, float)
    return (T[:, 2, 3] >= -depth) & (np.hypot(T[:, 0, 3], T[:, 1, 3]) < lateral)


def success_frames(
    data: EpisodeSet,
    episodes: NDArray[np.int64],
    window: int,
    seat: tuple[float, float] = (SuccessFitConfig.seat_depth, SuccessFitConfig.seat_lateral),
) -> tuple[NDArray[np.float32], NDArray[np.bool_], NDArray[np.int64]]:
    """(inputs (N, D), privileged label (N,), episode of each row) of the episodes' wrist frames."""
    xs, ys, es = [], [], []
    for k in episodes:
        ep = data.episode(int(k))
        steps = ep["wrist_step"]
        fts = ft_windows(ep["ft"], steps, window)
        plug = int(ep["plug_type"])
        xs.append(np.stack([inputs_of(f, w, plug) for f, w in zip(ep["wrist_features"], fts, strict=True)]))
        ys.append(seated_label(ep["priv_tip_in_port"][steps], *seat) & bool(ep["priv_seated"]))
        es.append(np.full(len(steps), int(k)))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(es)


def first_verdict(seated: NDArray[np.bool_], confirm: int) -> int | None:
    """Index of the frame at which `confirm` consecutive seated frames are complete, or None."""
    run = 0
    for i, s in enumerate(np.asarray(seated, bool)):
        run = run + 1 if s else 0
        if run >= confirm:
            return i
    return None


def fit_success(
    data: EpisodeSet, config: SuccessFitConfig = SuccessFitConfig()
) -> tuple[Head, dict[str, Any]]:
    """The head fitted on the training episodes and its figures on the held-out ones."""
    train, val = split_episodes(len(data), config.validation_fraction, config.fit.seed)
    x, y, _ = success_frames(data, train, config.ft_window, (config.seat_depth, config.seat_lateral))
    if y.all() or not y.any():
        raise ClassifierDataError(
            f"{data.root}: the training episodes hold {'no' if not y.any() else 'only'} seated frames; record "
            "more episodes (seated ones come from the `search` recipe, failures from the S1/S2 starts)"
        )
    head = fit_head(x, y.astype(np.int64), 2, config.fit)
    return head, evaluate_success(head, data, val, config) | {"train_episodes": train.tolist()}


def evaluate_success(
    head: Head, data: EpisodeSet, episodes: NDArray[np.int64], config: SuccessFitConfig
) -> dict[str, Any]:
    """Frame-level precision/recall of "seated", and per episode the classifier's verdict against the
    simulator's insertion event: the reward each would give (the bonus or none) on the same episodes."""
    x, y, ep_of = success_frames(data, episodes, config.ft_window, (config.seat_depth, config.seat_lateral))
    said = predict_proba(head, x)[:, 1] > config.threshold
    rows: list[dict[str, Any]] = []
    for k in episodes:
        sel = ep_of == int(k)
        fired = first_verdict(said[sel], config.confirm)
        ep = data.episode(int(k))
        steps = ep["wrist_step"]
        rows.append(
            {
                "episode": int(k),
                "seated": bool(ep["priv_seated"]),
                "fired": fired is not None,
                # steps before the simulator's event (the episode's last step) the verdict came
                "lead_steps": None if fired is None else int(steps[-1] - steps[fired]),
            }
        )
    seated = np.array([r["seated"] for r in rows])
    fired_episodes = np.array([r["fired"] for r in rows])
    leads = [r["lead_steps"] for r in rows if r["seated"] and r["fired"]]
    episode_pr = precision_recall(seated, fired_episodes)
    return {
        "validation_episodes": [int(k) for k in episodes],
        "frames": precision_recall(y, said),
        "episodes": episode_pr,
        "reward": {
            # the same episodes' terminal reward: the classifier's bonus against the simulator's event
            "agreement": float(np.mean(seated == fired_episodes)),
            "false_positives": episode_pr["fp"],
            "false_negatives": episode_pr["fn"],
            "seated_episodes": int(seated.sum()),
            "failed_episodes": int((~seated).sum()),
            "median_lead_steps": float(np.median(leads)) if leads else None,
        },
        "per_episode": rows,
        "threshold": config.threshold,
        "confirm": config.confirm,
    }


def save_success_model(
    directory: str | os.PathLike[str],
    head: Head,
    data: EpisodeSet,
    metrics: dict[str, Any],
    config: SuccessFitConfig,
) -> Path:
    manifest = {
        "inputs": {
            "wrist_views": {"image_size": WRIST_TRUNK.image_size, "trunk": data.manifest["wrist_trunk"]},
            "ft": {"window_steps": config.ft_window, "scale": list(FT_SCALE)},
            "plug_type": {"one_hot": 2},
        },
        "threshold": config.threshold,
        "confirm": config.confirm,
        "positive": {"seat_depth_m": config.seat_depth, "seat_lateral_m": config.seat_lateral},
        "data": {"path": str(data.root), "episodes": len(data)},
        "validation_fraction": config.validation_fraction,
        "metrics": metrics,
    }
    return save_model(directory, head, KIND, manifest, config.fit)


class SuccessDetector:
    """A saved success classifier over a stream of observations: `reset()` per episode, then
    `update(obs) -> bool` (seated, after `confirm` consecutive seated frames) every step."""

    def __init__(self, path: str | os.PathLike[str], features: FrameFeatures | None = None) -> None:
        self.head, self.meta = load_model(path, KIND)
        self.features = features or FrameFeatures(WRIST_TRUNK, 3)
        want = self.meta["inputs"]["wrist_views"]["trunk"]["sha256"]
        if self.features.sha256() != want:
            raise ClassifierDataError(
                f"{path}: fitted on features of another trunk (sha256 {want[:12]}...); refit it with "
                "`insertkit classify success` on a set recorded with this trunk"
            )
        self.window = int(self.meta["inputs"]["ft"]["window_steps"])
        self.threshold, self.confirm = float(self.meta["threshold"]), int(self.meta["confirm"])
        self.image_size = int(self.meta["inputs"]["wrist_views"]["image_size"])
        self.reset()

    def reset(self) -> None:
        self._ft: deque[NDArray[np.float32]] = deque(maxlen=self.window)
        self._run = 0
        self.probability = 0.0

    @torch.no_grad()
    def update(self, obs: Mapping[str, Any]) -> bool:
        images, ft, plug = (obs[k] for k in DEPLOY_KEYS)
        ft = np.nan_to_num(np.asarray(ft, np.float32))
        self._ft.append(ft)
        while len(self._ft) < self.window:  # the first step's F/T repeated, as in `ft_windows`
            self._ft.appendleft(self._ft[0])
        feats = self.features(np.asarray(images, np.uint8)[None])[0]
        x = inputs_of(feats.astype(np.float16), np.stack(self._ft), int(plug))
        self.probability = float(predict_proba(self.head, x[None])[0, 1])
        self._run = self._run + 1 if self.probability > self.threshold else 0
        return self._run >= self.confirm


class DoneWhenSeated:
    """A last-mile policy that ends on the success classifier's verdict: `policy` acts, and the action
    carries `done` (`insertkit.api.LastMileAction`) once the detector says seated, so the staged pipeline
    returns on the policy's own judgement, as it must on a real cell, which has no insertion event."""

    def __init__(self, policy: Any, detector: SuccessDetector) -> None:
        self.policy, self.detector = policy, detector
        self.name = f"{policy.name}+done"
        self.privileged = tuple(getattr(policy, "privileged", ()))  # the detector reads deploy inputs only

    def reset(self, task: Any, handoff: Any) -> None:
        self.policy.reset(task, handoff)
        self.detector.reset()

    def act(self, obs: Mapping[str, Any]) -> LastMileAction:
        delta, gains = parse_action(self.policy.act(obs))
        return LastMileAction(delta, gains, done=self.detector.update(obs))


class _Watched:
    """An env whose every observation also goes to the detector (reset with each episode); the rest of
    the env shows through."""

    def __init__(self, env: Any, detector: SuccessDetector) -> None:
        self.env, self.detector = env, detector

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self.detector.reset()
        self.detector.update(obs)
        return obs, info


class SuccessRewardEnv(_Watched):
    """Stands in for a `LastMileEnv` with the classifier's verdict in place of the insertion event: the
    shaping term is kept, the event's bonus is taken out, the success bonus is paid when the classifier
    says seated and the episode ends there (terminated). `info["insertion"]` stays the simulator's, so
    evaluations still count real seats."""

    def __init__(self, env: Any, detector: SuccessDetector) -> None:
        if int(env.config.image_size) != detector.image_size:
            raise ClassifierDataError(
                f"the success classifier reads {detector.image_size} px wrist views, the env renders "
                f"{env.config.image_size} px; train with --image-size {detector.image_size}"
            )
        super().__init__(env, detector)

    def step(self, action: Any) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        obs, reward, _, truncated, info = self.env.step(action)
        cfg = self.env.config
        reward -= terminal_bonus(info["insertion"], cfg)  # the simulator's event pays nothing here
        seated = self.detector.update(obs)
        if seated:
            reward += cfg.success_bonus
        truncated = truncated or (not seated and int(info["step"]) >= cfg.max_steps)
        info = {**info, "classifier_seated": seated, "classifier_probability": self.detector.probability}
        return obs, float(reward), seated, bool(truncated and not seated), info


class _Watch(_Watched):
    """Stands in for the env of a recipe episode: the detector runs on every observation, and the first
    step it says seated is kept with whether the true tip was at the seat then (privileged: the figure's
    ground truth only). The simulator still ends the episode on its own event."""

    def __init__(self, env: Any, detector: SuccessDetector, tolerance: float) -> None:
        super().__init__(env, detector)
        self.tolerance = float(tolerance)

    def reset(self, **kwargs: Any):
        obs, info = super().reset(**kwargs)
        self.fired_step: int | None = None
        self.fired_at_seat: bool | None = None
        return obs, info

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.detector.update(obs) and self.fired_step is None:
            self.fired_step = int(info["step"])
            self.fired_at_seat = at_seat(info["tip_in_port"], self.tolerance)
        return obs, reward, terminated, truncated, info


def evaluate_online(
    detector: SuccessDetector,
    config: RecordConfig,
    progress: Callable[[dict[str, Any]], None] = lambda row: None,
) -> dict[str, Any]:
    """The detector at every step of `config.episodes` fresh recipe episodes (`RecipeRunner`; use a seed
    apart from the training set's), against the simulator's event on the same episodes: the reward each
    would pay. A verdict while the true tip is not at the seat is a premature bonus."""
    runner = RecipeRunner(config)
    watch = _Watch(runner.rollout.env, detector, config.seat_tolerance)
    # A stand-in passing LastMileEnv's interface through, not a subclass.
    runner.rollout.env = watch  # type: ignore[assignment]
    rows: list[dict[str, Any]] = []
    try:
        for i in range(config.episodes):
            recipe, res = runner.episode(i)
            row = {
                "index": i,
                "recipe": recipe,
                "plug_type": res.plug_type,
                "seated": res.insertion == "correct",
                "fired": watch.fired_step is not None,
                "fired_step": watch.fired_step,
                "fired_at_seat": watch.fired_at_seat,
                "steps": res.steps,
            }
            rows.append(row)
            progress(row)
    finally:
        runner.close()
    seated = np.array([r["seated"] for r in rows])
    fired = np.array([r["fired"] for r in rows])
    leads = [r["steps"] - r["fired_step"] for r in rows if r["seated"] and r["fired"]]
    pr = precision_recall(seated, fired)
    return {
        "episodes": pr,
        "reward": {
            "agreement": float(np.mean(seated == fired)),
            "false_positives": pr["fp"],
            "false_negatives": pr["fn"],
            "premature": int(sum(r["fired"] and not r["fired_at_seat"] for r in rows)),
            "seated_episodes": int(seated.sum()),
            "failed_episodes": int((~seated).sum()),
            "median_lead_steps": float(np.median(leads)) if leads else None,
        },
        "per_episode": rows,
        "seed": config.seed,
        "recipes": list(config.recipes),
    }


__all__ = [
    "DEPLOY_KEYS",
    "DoneWhenSeated",
    "SuccessDetector",
    "SuccessFitConfig",
    "SuccessRewardEnv",
    "evaluate_online",
    "evaluate_success",
    "first_verdict",
    "fit_success",
    "ft_windows",
    "inputs_of",
    "save_success_model",
    "seated_label",
    "success_frames",
]
