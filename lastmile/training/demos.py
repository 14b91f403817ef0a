"""Demonstrations for the last mile: record an episode policy (the privileged teacher by default) as
transitions in the last-mile observation and action spaces, cut relative to the port mouth, and store
them as sharded `.npz` files with a JSON manifest that load without unpickling anything.

What is recorded, per policy step (the teacher commands a TCP target every 50 ms):

- the deploy observation *before* the step, as the policy API defines it (`insertkit.api`, which
  `sim.env.LastMileEnv` observes too: uint8 images, tared F/T, TCP pose and twist, plug type);
- the action: the TCP-frame delta between consecutive commanded targets, `inv(cmd_prev) @ cmd_next`,
  as the raw `[dx dy dz rx ry rz]` (m, rad) and normalized by the action scale (|a| <= 1 is what the
  last-mile action space can make; larger values are kept, not clipped, and counted in the manifest);
- privileged state (true tip pose in the port frame, standoff, lateral error, true port and grasp) in
  separate `priv_*` / `episode_*` fields, for reward labelling only.

Mouth-relative filtering: an episode's kept segment starts at the first observation whose true tip is
within `handoff` of the port *mouth* along the axis and within `lateral_radius` of the axis, and runs to
the end of the episode. SFP and SC mouth-to-seat depths differ (45.8 vs 15.6 mm), so a cut relative to
the seat would start the two plugs at different phases. Images are rendered only inside the segment.

The format is described field by field in `docs/demos.md` and in the manifest's `fields`.

One idea in one file (about 460 lines): recording and loading demonstrations, the two sides of one storage
format.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from insertkit.api import CAMERAS, DEFAULT_ACTION_SCALE, IMAGE_SIZE, OBSERVATION_FIELDS, OBSERVATION_KEYS
from insertkit.atomic import atomic_write, atomic_write_json
from insertkit.board.config import Trial
from insertkit.errors import InsertkitError
from insertkit.geometry_ctrl.actions import action_from_targets
from insertkit.lastmile.interface import Observation
from insertkit.scoring import InsertionOutcome
from insertkit.sim.trace import insertion_of
from insertkit.sim.workcell import SimulationUnstableError, TaskTimeoutError, Workcell
from insertkit.sim.world import WORLD_T_ROBOT_BASE, WorldOptions
from insertkit.transforms import Mat4

FORMAT = "insertkit-demos"
VERSION = 1
MANIFEST = "manifest.json"


def _observation_field(key: str) -> dict[str, str]:
    """The manifest entry of an observation key, from the policy API's spec: M rows of its shape ("n" is
    the image size)."""
    f = OBSERVATION_FIELDS[key]
    dims = ", ".join(["M", *map(str, f.shape)])
    return {"dtype": f.dtype, "shape": f"({dims})" if f.shape else f"({dims},)", "meaning": f.meaning}


FIELDS: dict[str, dict[str, str]] = {
    # per observation (M rows in a shard)
    **{f"obs_{k}": _observation_field(k) for k in OBSERVATION_KEYS},
    "obs_episode": {"dtype": "int64", "shape": "(M,)", "meaning": "episode index in the manifest"},
    "obs_step": {"dtype": "int64", "shape": "(M,)", "meaning": "policy step in the episode"},
    "obs_time": {"dtype": "float64", "shape": "(M,)", "meaning": "episode time (s)"},
    "cmd_world_T_tcp": {"dtype": "float64", "shape": "(M, 4, 4)", "meaning": "commanded TCP target"},
    "priv_tip_in_port": {"dtype": "float64", "shape": "(M, 4, 4)", "meaning": "PRIVILEGED true tip pose"},
    "priv_standoff": {"dtype": "float64", "shape": "(M,)", "meaning": "PRIVILEGED tip to mouth (m), <0 in"},
    "priv_lateral": {"dtype": "float64", "shape": "(M,)", "meaning": "PRIVILEGED tip off the axis (m)"},
    # per transition (N rows)
    "obs_index": {"dtype": "int64", "shape": "(N,)", "meaning": "row of the observation in this shard"},
    "next_obs_index": {"dtype": "int64", "shape": "(N,)", "meaning": "row of the next observation"},
    "action": {"dtype": "float32", "shape": "(N, 6)", "meaning": "TCP-frame delta / action_scale"},
    "action_raw": {"dtype": "float64", "shape": "(N, 6)", "meaning": "TCP-frame delta (m, rad)"},
    "terminated": {"dtype": "bool", "shape": "(N,)", "meaning": "the insertion event fired in this step"},
    "truncated": {"dtype": "bool", "shape": "(N,)", "meaning": "last step of an episode without event"},
    "priv_insertion": {"dtype": "int8", "shape": "(N,)", "meaning": "PRIVILEGED 0 none, 1 target, 2 wrong"},
    "episode": {"dtype": "int64", "shape": "(N,)", "meaning": "episode index in the manifest"},
    # per episode (E rows)
    "episode_index": {"dtype": "int64", "shape": "(E,)", "meaning": "episode index in the manifest"},
    "episode_world_T_port": {"dtype": "float64", "shape": "(E, 4, 4)", "meaning": "PRIVILEGED port pose"},
    "episode_tcp_T_tip": {"dtype": "float64", "shape": "(E, 4, 4)", "meaning": "PRIVILEGED true grasp"},
    "episode_entrance_depth": {"dtype": "float64", "shape": "(E,)", "meaning": "mouth to seat (m)"},
}


class DemoFormatError(InsertkitError, ValueError):
    """A demonstration folder that is not in this format (or another version, or inconsistent)."""


@dataclass(frozen=True)
class DemoConfig:
    handoff: float = 0.04  # m before the mouth where the kept segment starts
    lateral_radius: float = 0.005  # m around the axis the tip must be in for the segment to start
    image_size: int = IMAGE_SIZE
    action_scale: tuple[float, float] = DEFAULT_ACTION_SCALE
    episodes_per_shard: int = 8
    keep_failures: bool = False  # keep episodes without a correct insertion event

    def __post_init__(self) -> None:
        if not np.isfinite(self.handoff) or self.handoff < 0:
            raise ValueError(f"DemoConfig.handoff must be a standoff >= 0 m, got {self.handoff!r}")
        if self.lateral_radius <= 0:
            raise ValueError(f"DemoConfig.lateral_radius must be > 0 m, got {self.lateral_radius!r}")
        if int(self.image_size) != self.image_size or self.image_size < 8:
            raise ValueError(f"DemoConfig.image_size must be an integer >= 8, got {self.image_size!r}")
        if int(self.episodes_per_shard) != self.episodes_per_shard or self.episodes_per_shard < 1:
            raise ValueError(f"DemoConfig.episodes_per_shard must be >= 1, got {self.episodes_per_shard!r}")


# --- recording ------------------------------------------------------------------------------------
class _RecordingCell:
    """The cell, as the policy sees it, with `move` recording observation, command and privileged state."""

    def __init__(self, cell: Workcell, config: DemoConfig) -> None:
        self._cell, self._config = cell, config
        self.cmd = WORLD_T_ROBOT_BASE @ cell.interp.current
        self.rows: list[dict[str, Any]] = []
        self.started = False

    def __getattr__(self, name: str) -> Any:
        return getattr(self._cell, name)

    def _snapshot(self) -> dict[str, Any]:
        cell, c = self._cell, self._config
        tip = cell.tip_in_port()
        standoff = float(-tip[2, 3] - cell.entrance_depth())
        lateral = float(np.hypot(tip[0, 3], tip[1, 3]))
        if not self.started and standoff <= c.handoff and lateral <= c.lateral_radius:
            self.started = True
        row: dict[str, Any] = {"started": self.started, "time": cell.time, "cmd": self.cmd.copy()}
        if self.started:
            obs = Observation(cell, c.image_size)
            row["obs"] = {k: np.asarray(obs[k]).copy() for k in OBSERVATION_KEYS}
            row.update(tip=tip, standoff=standoff, lateral=lateral)
        return row

    def move(self, world_T_target: Mat4, gains: Any = None, duration: float = 0.05) -> None:
        row = self._snapshot()
        target = np.asarray(world_T_target, float).copy()
        row["next_cmd"] = target
        self.rows.append(row)
        self.cmd = target
        self._cell.move(target, gains, duration)
        row["event"] = self._cell.event

    def finish(self) -> dict[str, Any]:
        return self._snapshot()


@dataclass
class DemoEpisode:
    trial: str
    seed: int
    plug_type: str
    target: str
    success: bool
    status: str  # "ok", "aborted", "timeout"
    obs: dict[str, NDArray]  # per kept observation
    cmd: NDArray[np.float64]
    time: NDArray[np.float64]
    priv_tip_in_port: NDArray[np.float64]
    priv_standoff: NDArray[np.float64]
    priv_lateral: NDArray[np.float64]
    action_raw: NDArray[np.float64]  # per transition
    action: NDArray[np.float32]
    terminated: NDArray[np.bool_]
    insertion: NDArray[np.int8]
    first_step: int  # policy step of the first kept observation
    world_T_port: Mat4 = field(repr=False, default_factory=lambda: np.eye(4))
    tcp_T_tip: Mat4 = field(repr=False, default_factory=lambda: np.eye(4))
    entrance_depth: float = 0.0

    @property
    def transitions(self) -> int:
        return len(self.action)


def record_episode(
    trial: Trial,
    seed: int,
    policy_factory: Callable[[], Any],
    config: DemoConfig | None = None,
    world: WorldOptions | None = None,
) -> DemoEpisode:
    """Run one episode of an episode policy (`insert(cell) -> bool`) and keep its mouth-relative segment."""
    c = config or DemoConfig()
    n = c.image_size
    cell = Workcell(
        trial, seed=seed, options=world or WorldOptions(camera_scale=n / 1024, overview_size=(n, n))
    )
    cell.time_limit = float(trial.task.time_limit)
    rec = _RecordingCell(cell, c)
    status = "ok"
    try:
        policy_factory().insert(rec)
    except SimulationUnstableError:
        status = "aborted"
    except TaskTimeoutError:
        status = "timeout"
    last = rec.finish()
    task = cell.task
    target = (task.target_module_name, task.port_name)
    success = status == "ok" and insertion_of(cell.event, task) is InsertionOutcome.CORRECT
    rows = [r for r in rec.rows if r["started"]]
    obs_rows = [*rows, last] if rows else []
    E = cell.entrance_depth()
    ep = DemoEpisode(
        trial=trial.name,
        seed=seed,
        plug_type=cell.plug_type,
        target=f"{target[0]}/{target[1]}",
        success=success,
        status=status,
        obs={
            k: np.stack([r["obs"][k] for r in obs_rows]) if obs_rows else np.zeros(0)
            for k in OBSERVATION_KEYS
        },
        cmd=np.array([r["cmd"] for r in obs_rows]).reshape(-1, 4, 4),
        time=np.array([r["time"] for r in obs_rows], float),
        priv_tip_in_port=np.array([r["tip"] for r in obs_rows]).reshape(-1, 4, 4),
        priv_standoff=np.array([r["standoff"] for r in obs_rows], float),
        priv_lateral=np.array([r["lateral"] for r in obs_rows], float),
        action_raw=np.zeros((len(rows), 6)),
        action=np.zeros((len(rows), 6), np.float32),
        terminated=np.zeros(len(rows), bool),
        insertion=np.zeros(len(rows), np.int8),
        first_step=len(rec.rows) - len(rows),
        world_T_port=cell.port().world_T_port.copy(),
        tcp_T_tip=cell.tcp_T_tip_true.copy(),
        entrance_depth=E,
    )
    for i, r in enumerate(rows):
        a, raw = action_from_targets(r["cmd"], r["next_cmd"], c.action_scale)
        ep.action[i], ep.action_raw[i] = a, raw
        ev = r.get("event")
        if ev is not None and (i == 0 or rows[i - 1].get("event") is None):
            ep.terminated[i] = True
            ep.insertion[i] = 1 if insertion_of(ev, task) is InsertionOutcome.CORRECT else 2
    cell.close()
    return ep


# --- writing --------------------------------------------------------------------------------------
def _shard_arrays(episodes: Sequence[tuple[int, DemoEpisode]]) -> dict[str, NDArray]:
    cols: dict[str, list[NDArray]] = {}

    def add(key: str, value: NDArray) -> None:
        cols.setdefault(key, []).append(np.asarray(value))

    m0 = 0
    for index, ep in episodes:
        m, n = len(ep.time), ep.transitions
        for k in OBSERVATION_KEYS:
            add(f"obs_{k}", ep.obs[k])
        add("obs_episode", np.full(m, index, np.int64))
        add("obs_step", ep.first_step + np.arange(m, dtype=np.int64))
        add("obs_time", ep.time)
        add("cmd_world_T_tcp", ep.cmd)
        add("priv_tip_in_port", ep.priv_tip_in_port)
        add("priv_standoff", ep.priv_standoff)
        add("priv_lateral", ep.priv_lateral)
        add("obs_index", m0 + np.arange(n, dtype=np.int64))
        add("next_obs_index", m0 + 1 + np.arange(n, dtype=np.int64))
        add("action", ep.action.astype(np.float32))
        add("action_raw", ep.action_raw)
        add("terminated", ep.terminated)
        trunc = np.zeros(n, bool)
        if n and not ep.terminated.any():
            trunc[-1] = True
        add("truncated", trunc)
        add("priv_insertion", ep.insertion)
        add("episode", np.full(n, index, np.int64))
        add("episode_index", np.array([index], np.int64))
        add("episode_world_T_port", ep.world_T_port[None])
        add("episode_tcp_T_tip", ep.tcp_T_tip[None])
        add("episode_entrance_depth", np.array([ep.entrance_depth]))
        m0 += m
    dtypes = {k: np.dtype(v["dtype"]) for k, v in FIELDS.items()}
    return {k: np.concatenate(v).astype(dtypes[k], copy=False) for k, v in cols.items()}


def write_shard(path: Path, episodes: Sequence[tuple[int, DemoEpisode]]) -> dict[str, Any]:
    arrays = _shard_arrays(episodes)
    atomic_write(path, lambda f: np.savez_compressed(f, **cast(dict[str, Any], arrays)))
    return {
        "file": path.name,
        "episodes": [i for i, _ in episodes],
        "observations": len(arrays["obs_time"]),
        "transitions": len(arrays["action"]),
    }


def _episode_entry(index: int, ep: DemoEpisode, shard: int) -> dict[str, Any]:
    return {
        "index": index,
        "trial": ep.trial,
        "seed": ep.seed,
        "plug_type": ep.plug_type,
        "target": ep.target,
        "success": ep.success,
        "status": ep.status,
        "transitions": ep.transitions,
        "first_step": ep.first_step,
        "shard": shard,
        "max_abs_action": float(np.abs(ep.action).max()) if ep.transitions else 0.0,
    }


def record_demos(
    trials: Sequence[Trial],
    out_dir: str | os.PathLike[str],
    policy_factory: Callable[[], Any],
    seed: int,
    config: DemoConfig | None = None,
    policy_name: str = "teacher",
    progress: Callable[[DemoEpisode], None] | None = None,
    command: str | None = None,
) -> dict[str, Any]:
    """Record trial i with seed `seed + i`, writing a shard every `episodes_per_shard` kept episodes and
    the manifest after each shard (atomically), so an interrupted run keeps whole shards. Running the
    same command again resumes after the last trial the manifest covers."""
    c = config or DemoConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    settings = {
        "policy": policy_name,
        "seed": seed,
        "trials": len(trials),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(c).items()},
        "trial_names": [t.name for t in trials],
    }
    manifest_path = out / MANIFEST
    if manifest_path.exists():
        manifest = read_manifest(out)
        if manifest.get("settings") != json.loads(json.dumps(settings)):
            raise DemoFormatError(
                f"{out} already holds demonstrations recorded with other settings; use a new --out folder "
                "or the same command to resume"
            )
    else:
        manifest = {
            "format": FORMAT,
            "version": VERSION,
            "command": command,
            "settings": settings,
            "action_scale": list(c.action_scale),
            "image_size": c.image_size,
            "cameras": list(CAMERAS),
            "fields": FIELDS,
            "shards": [],
            "episodes": [],
            "dropped": [],
            "next_trial": 0,
            "complete": False,
        }
    pending: list[tuple[int, DemoEpisode]] = []

    def flush() -> None:
        if not pending:
            return
        shard = len(manifest["shards"])
        entry = write_shard(out / f"shard_{shard:05d}.npz", pending)
        manifest["shards"].append(entry)
        manifest["episodes"] += [_episode_entry(i, ep, shard) for i, ep in pending]
        pending.clear()

    for i in range(int(manifest["next_trial"]), len(trials)):
        ep = record_episode(trials[i], seed + i, policy_factory, c)
        if progress:
            progress(ep)
        if ep.transitions and (ep.success or c.keep_failures):
            pending.append((len(manifest["episodes"]) + len(pending), ep))
        else:
            manifest["dropped"].append(
                {"trial": ep.trial, "seed": ep.seed, "status": ep.status, "success": ep.success}
            )
        if len(pending) >= c.episodes_per_shard or i == len(trials) - 1:
            flush()
            manifest["next_trial"] = i + 1
            manifest["complete"] = i == len(trials) - 1
            atomic_write_json(manifest_path, manifest)
    if not manifest["complete"]:
        manifest["complete"] = True
        atomic_write_json(manifest_path, manifest)
    return manifest


# --- reading --------------------------------------------------------------------------------------
def read_manifest(path: str | os.PathLike[str]) -> dict[str, Any]:
    p = Path(path)
    p = p / MANIFEST if p.is_dir() else p
    if not p.is_file():
        raise DemoFormatError(f"{p}: no demonstration manifest; record with `insertkit demos record`")
    try:
        manifest = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise DemoFormatError(f"{p}: not valid JSON ({e})") from e
    if manifest.get("format") != FORMAT or manifest.get("version") != VERSION:
        raise DemoFormatError(
            f"{p}: format {manifest.get('format')!r} version {manifest.get('version')!r}; "
            f"this insertkit reads {FORMAT!r} version {VERSION}"
        )
    return manifest


class DemoSet:
    """A recorded demonstration folder. Shards load with `np.load(allow_pickle=False)`."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.root = Path(path)
        self.manifest = read_manifest(self.root)
        self.episodes: list[dict[str, Any]] = self.manifest["episodes"]

    def __len__(self) -> int:
        return sum(s["transitions"] for s in self.manifest["shards"])

    @property
    def action_scale(self) -> tuple[float, float]:
        lin, rot = self.manifest["action_scale"]
        return float(lin), float(rot)

    def shard(self, k: int) -> dict[str, NDArray]:
        entry = self.manifest["shards"][k]
        with np.load(self.root / entry["file"], allow_pickle=False) as z:
            arrays = {name: z[name] for name in z.files}
        missing = sorted(set(FIELDS) - set(arrays))
        if missing:
            raise DemoFormatError(f"{entry['file']}: missing fields {missing}")
        if len(arrays["action"]) != entry["transitions"]:
            raise DemoFormatError(
                f"{entry['file']}: {len(arrays['action'])} transitions, manifest says {entry['transitions']}"
            )
        return arrays

    def shards(self) -> Iterator[dict[str, NDArray]]:
        for k in range(len(self.manifest["shards"])):
            yield self.shard(k)

    def transitions(self) -> Iterator[dict[str, Any]]:
        """One dict of arrays per shard with `obs`, `next_obs` (dicts of the observation keys),
        `action`, `action_raw`, `terminated`, `truncated`, `episode`, and the privileged `priv` dict
        (tip in port, standoff, lateral error of obs and next obs; insertion) for reward labelling."""
        for a in self.shards():
            i, j = a["obs_index"], a["next_obs_index"]
            yield {
                "obs": {k: a[f"obs_{k}"][i] for k in OBSERVATION_KEYS},
                "next_obs": {k: a[f"obs_{k}"][j] for k in OBSERVATION_KEYS},
                "action": a["action"],
                "action_raw": a["action_raw"],
                "terminated": a["terminated"],
                "truncated": a["truncated"],
                "episode": a["episode"],
                "priv": {
                    "tip_in_port": a["priv_tip_in_port"][i],
                    "next_tip_in_port": a["priv_tip_in_port"][j],
                    "standoff": a["priv_standoff"][i],
                    "next_standoff": a["priv_standoff"][j],
                    "lateral": a["priv_lateral"][i],
                    "next_lateral": a["priv_lateral"][j],
                    "insertion": a["priv_insertion"],
                },
            }
