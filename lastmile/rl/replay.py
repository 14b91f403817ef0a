"""Replay buffers: fixed-capacity numpy rings of transitions, saved atomically as npz (no pickle).

A transition is (obs, action, reward, next_obs, terminated, truncated); obs is a dict of arrays whose
shapes and dtypes a `FieldSpec` per key fixes: images as uint8, precomputed frozen-trunk features as
float16, states as float32, discrete entries (plug type) as int64. Values keep their dtype in the buffer
and in the sampled batch; the encoder converts. The buffer is a ring: once full, the oldest transition is
overwritten. The fixed demonstration prior is simply a buffer sized to hold all demonstrations.

`gather(idx)` returns a batch dict for an index array of any shape (the samplers use (G, B)):
`{"obs": {...}, "action", "reward", "next_obs": {...}, "terminated", "truncated"}`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from insertkit.atomic import atomic_write
from insertkit.errors import InsertkitError

FORMAT = "insertkit.replay/1"


class ReplayFormatError(InsertkitError, ValueError):
    """A replay file or a transition does not match the buffer's field specs."""


@dataclass(frozen=True)
class FieldSpec:
    """Shape (without the batch axis) and numpy dtype name of one observation entry."""

    shape: tuple[int, ...]
    dtype: str

    def to_json(self) -> dict[str, Any]:
        return {"shape": list(self.shape), "dtype": self.dtype}


def specs_from_space(
    space: spaces.Dict, overrides: Mapping[str, FieldSpec] | None = None
) -> dict[str, FieldSpec]:
    """Field specs of a gymnasium Dict observation space (Box keeps its shape and dtype, Discrete becomes
    an int64 scalar); `overrides` replaces or adds keys (e.g. `features` float16 instead of `images`)."""
    out: dict[str, FieldSpec] = {}
    for name, sub in space.spaces.items():
        if isinstance(sub, spaces.Box):
            out[name] = FieldSpec(tuple(sub.shape), np.dtype(sub.dtype).name)
        elif isinstance(sub, spaces.Discrete):
            out[name] = FieldSpec((), "int64")
        else:
            raise ReplayFormatError(
                f"observation key {name!r}: unsupported space {type(sub).__name__}; use Box or Discrete"
            )
    for name, spec in (overrides or {}).items():
        out[name] = spec
    return out


class ReplayBuffer:
    """A ring of transitions with per-key observation specs (module docstring)."""

    def __init__(self, obs_specs: Mapping[str, FieldSpec], action_dim: int, capacity: int) -> None:
        if int(capacity) < 1 or int(action_dim) < 1:
            raise ValueError(
                f"ReplayBuffer needs capacity >= 1 and action_dim >= 1, got {capacity}, {action_dim}"
            )
        if not obs_specs:
            raise ValueError("ReplayBuffer needs at least one observation field")
        self.obs_specs = {
            k: FieldSpec(tuple(int(s) for s in v.shape), np.dtype(v.dtype).name) for k, v in obs_specs.items()
        }
        self.action_dim, self.capacity = int(action_dim), int(capacity)
        self._arrays: dict[str, NDArray[Any]] = {}
        for k, spec in self.obs_specs.items():
            self._arrays[f"obs/{k}"] = np.zeros((self.capacity, *spec.shape), spec.dtype)
            self._arrays[f"next_obs/{k}"] = np.zeros((self.capacity, *spec.shape), spec.dtype)
        self._arrays["action"] = np.zeros((self.capacity, self.action_dim), np.float32)
        self._arrays["reward"] = np.zeros(self.capacity, np.float32)
        self._arrays["terminated"] = np.zeros(self.capacity, bool)
        self._arrays["truncated"] = np.zeros(self.capacity, bool)
        self._size = 0
        self._next = 0  # ring position of the next write

    def __len__(self) -> int:
        return self._size

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._arrays.values())

    def add(
        self,
        obs: Mapping[str, Any],
        action: Any,
        reward: float,
        next_obs: Mapping[str, Any],
        terminated: bool,
        truncated: bool = False,
    ) -> None:
        """Append one transition."""
        self.add_batch(
            {k: np.asarray(v)[None] for k, v in obs.items()},
            np.asarray(action, np.float32).reshape(1, -1),
            np.asarray([reward], np.float32),
            {k: np.asarray(v)[None] for k, v in next_obs.items()},
            np.asarray([terminated], bool),
            np.asarray([truncated], bool),
        )

    def add_batch(
        self,
        obs: Mapping[str, Any],
        action: Any,
        reward: Any,
        next_obs: Mapping[str, Any],
        terminated: Any,
        truncated: Any | None = None,
    ) -> None:
        """Append N transitions (arrays with a leading axis N) in order."""
        action = np.asarray(action, np.float32)
        n = action.shape[0]
        cols: dict[str, NDArray[Any]] = {
            "action": action,
            "reward": np.asarray(reward, np.float32).reshape(n),
            "terminated": np.asarray(terminated, bool).reshape(n),
            "truncated": np.zeros(n, bool) if truncated is None else np.asarray(truncated, bool).reshape(n),
        }
        if action.shape != (n, self.action_dim) or not np.all(np.isfinite(action)):
            raise ReplayFormatError(
                f"action must be finite with shape ({n}, {self.action_dim}), got {action.shape}"
            )
        if not np.all(np.isfinite(cols["reward"])):
            raise ReplayFormatError("reward must be finite")
        for prefix, d in (("obs", obs), ("next_obs", next_obs)):
            missing = sorted(set(self.obs_specs) - set(d))
            if missing:
                raise ReplayFormatError(
                    f"{prefix} lacks key(s) {missing}; the buffer holds {sorted(self.obs_specs)}"
                )
            for k, spec in self.obs_specs.items():
                v = np.asarray(d[k])
                if v.shape != (n, *spec.shape):
                    raise ReplayFormatError(
                        f"{prefix}[{k!r}] must have shape {(n, *spec.shape)}, got {v.shape}"
                    )
                cols[f"{prefix}/{k}"] = v
        if n > self.capacity:  # only the newest `capacity` rows survive
            cols = {k: v[n - self.capacity :] for k, v in cols.items()}
            n = self.capacity
        rows = (self._next + np.arange(n)) % self.capacity
        for k, v in cols.items():
            self._arrays[k][rows] = v
        self._next = int((self._next + n) % self.capacity)
        self._size = min(self.capacity, self._size + n)

    def column(self, key: str) -> NDArray[Any]:
        """A read-only view of the stored rows [0, len) of one column, e.g. `"obs/plug_type"`."""
        view = self._arrays[key][: self._size]
        view.flags.writeable = False
        return view

    def gather(self, idx: NDArray[np.integer]) -> dict[str, Any]:
        """The transitions at `idx` (any shape); raises if an index is not a stored row."""
        idx = np.asarray(idx)
        if idx.size and (idx.min() < 0 or idx.max() >= self._size):
            raise IndexError(f"replay indices must lie in [0, {self._size}), got [{idx.min()}, {idx.max()}]")
        a = self._arrays
        return {
            "obs": {k: a[f"obs/{k}"][idx] for k in self.obs_specs},
            "action": a["action"][idx],
            "reward": a["reward"][idx],
            "next_obs": {k: a[f"next_obs/{k}"][idx] for k in self.obs_specs},
            "terminated": a["terminated"][idx],
            "truncated": a["truncated"][idx],
        }

    def resized(self, capacity: int) -> ReplayBuffer:
        """A copy with room for `capacity` rows (its rows in index order; e.g. a prior that will grow)."""
        if capacity < self._size:
            raise ValueError(f"ReplayBuffer.resized: capacity {capacity} < the {self._size} rows held")
        out = ReplayBuffer(self.obs_specs, self.action_dim, capacity)
        if self._size:
            b = self.gather(np.arange(self._size))
            out.add_batch(b["obs"], b["action"], b["reward"], b["next_obs"], b["terminated"], b["truncated"])
        return out

    # --- persistence ----------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the stored rows and the ring position to one npz, atomically (temp file + rename)."""
        meta = {
            "format": FORMAT,
            "capacity": self.capacity,
            "action_dim": self.action_dim,
            "size": self._size,
            "next": self._next,
            "obs_specs": {k: v.to_json() for k, v in self.obs_specs.items()},
        }
        arrays = {k: v[: self._size] for k, v in self._arrays.items()}
        arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode("utf-8"), np.uint8)
        return atomic_write(path, lambda f: np.savez(f, **cast(dict[str, Any], arrays)))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReplayBuffer:
        """Read a buffer written by `save` (exact copy: same rows, same ring position)."""
        path = Path(path)
        if not path.is_file():
            raise ReplayFormatError(f"replay file {path} does not exist")
        with np.load(path, allow_pickle=False) as z:
            if "__meta__" not in z.files:
                raise ReplayFormatError(f"{path} is not an insertkit replay file (no __meta__ entry)")
            meta = json.loads(z["__meta__"].tobytes().decode("utf-8"))
            if meta.get("format") != FORMAT:
                raise ReplayFormatError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
            specs = {k: FieldSpec(tuple(v["shape"]), v["dtype"]) for k, v in meta["obs_specs"].items()}
            buf = cls(specs, meta["action_dim"], meta["capacity"])
            n = int(meta["size"])
            for k in buf._arrays:
                if k not in z.files or z[k].shape[0] != n:
                    raise ReplayFormatError(f"{path}: column {k!r} missing or not {n} rows long")
                buf._arrays[k][:n] = z[k]
            buf._size, buf._next = n, int(meta["next"])
        return buf
