"""Symmetric sampling (RLPD): every batch is an exact share from the fixed prior and the rest online, and
the prior share is stratified by an observation key (plug type) with exact counts per stratum.

`split_counts` is the pure allocation rule (largest remainder), `SymmetricSampler` draws index arrays
for G batches at once (one per critic update of a UTD round) from an explicit numpy Generator whose
state is checkpointed. Rows are drawn uniformly with replacement within each stratum and online.
Within a batch the prior rows come first, then the online rows; `batch["source"]` marks them (0 prior,
1 online).

With a recovery buffer (HIL-SERL's third buffer of error-state recoveries) and `recovery_fraction`, each
batch is prior : online : recovery in exact counts (`counts`: 4 : 4 : 2 is `prior_fraction=0.4,
recovery_fraction=0.2`), recovery rows last (source 2). Until the recovery buffer holds a row, its share
is drawn online (`sizes()` reports both); the prior share keeps its plug-type strata either way.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from insertkit.errors import InsertkitError
from insertkit.lastmile.rl.replay import ReplayBuffer


class EmptyBufferError(InsertkitError, ValueError):
    """A batch needs rows from a buffer (or a stratum of the prior) that holds none."""


def split_counts(total: int, weights: Sequence[float]) -> list[int]:
    """Integers summing to `total`, proportional to `weights` (largest remainder; ties to the first)."""
    w = np.asarray(weights, dtype=float)
    if total < 0 or w.ndim != 1 or w.size == 0 or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(
            f"split_counts needs total >= 0 and non-negative weights with a positive sum, got {total}, {weights}"
        )
    exact = total * w / w.sum()
    counts = np.floor(exact).astype(int)
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: total - counts.sum()]] += 1
    return counts.tolist()


@dataclass(frozen=True)
class SamplerConfig:
    batch_size: int = 256
    prior_fraction: float = 0.5  # RLPD's symmetric sampling
    stratify_key: str | None = "plug_type"  # obs key of the prior to stratify on; None: uniform prior
    strata: tuple[int, ...] = (0, 1)  # values of the key (0 sfp, 1 sc)
    strata_weights: tuple[float, ...] | None = None  # None: equal counts per stratum
    recovery_fraction: float = 0.0  # share of the recovery buffer (0: RLPD's two buffers)

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise ValueError(f"SamplerConfig.batch_size must be >= 1, got {self.batch_size}")
        if not 0.0 <= self.prior_fraction <= 1.0:
            raise ValueError(f"SamplerConfig.prior_fraction must be in [0, 1], got {self.prior_fraction}")
        if not 0.0 <= self.recovery_fraction <= 1.0 - self.prior_fraction:
            raise ValueError(
                f"SamplerConfig.recovery_fraction must be in [0, 1 - prior_fraction], got {self.recovery_fraction}"
            )
        if self.strata_weights is not None and len(self.strata_weights) != len(self.strata):
            raise ValueError(
                f"SamplerConfig.strata_weights needs one weight per stratum {self.strata}, got {self.strata_weights}"
            )

    @property
    def n_prior(self) -> int:
        return round(self.batch_size * self.prior_fraction)

    @property
    def n_recovery(self) -> int:
        return round(self.batch_size * self.recovery_fraction)

    def counts(self) -> tuple[int, int, int]:
        """(prior, online, recovery) rows of every batch (recovery's go online while it is empty)."""
        return self.n_prior, self.batch_size - self.n_prior - self.n_recovery, self.n_recovery

    def stratum_counts(self) -> list[int]:
        """Prior rows per stratum in every batch."""
        weights = self.strata_weights or (1.0,) * len(self.strata)
        return split_counts(self.n_prior, weights)


class SymmetricSampler:
    """Draws batches of `config.batch_size`: `n_prior` from `prior` (stratified), the rest from `online`."""

    def __init__(
        self,
        prior: ReplayBuffer | None,
        online: ReplayBuffer | None,
        config: SamplerConfig,
        seed: int,
        recovery: ReplayBuffer | None = None,
    ) -> None:
        self.prior, self.online, self.config, self.recovery = prior, online, config, recovery
        self.rng = np.random.default_rng(seed)
        self._strata_cache: tuple[int, list[NDArray[np.int64]]] | None = None

    def _strata(self) -> list[NDArray[np.int64]]:
        """Row indices of the prior per stratum (recomputed when the prior grew)."""
        assert self.prior is not None
        n = len(self.prior)
        if self._strata_cache is None or self._strata_cache[0] != n:
            key = self.config.stratify_key
            if key is None:
                rows = [np.arange(n, dtype=np.int64)]
            else:
                values = self.prior.column(f"obs/{key}").reshape(n)
                rows = [np.flatnonzero(values == s).astype(np.int64) for s in self.config.strata]
            self._strata_cache = (n, rows)
        return self._strata_cache[1]

    def recovery_active(self) -> bool:
        return self.config.n_recovery > 0 and self.recovery is not None and len(self.recovery) > 0

    def sample_indices(
        self, n_batches: int = 1
    ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]]:
        """(prior rows (G, n_prior), online rows (G, n_online), recovery rows (G, n_recovery)); the prior
        columns are grouped by stratum in `config.strata` order."""
        cfg = self.config
        n_prior, n_online, n_recovery = cfg.counts()
        if not self.recovery_active():
            n_online, n_recovery = n_online + n_recovery, 0
        prior_idx = np.zeros((n_batches, n_prior), np.int64)
        if n_prior:
            if self.prior is None or len(self.prior) == 0:
                raise EmptyBufferError(f"the batch takes {n_prior} prior rows but the prior buffer is empty")
            keyed = cfg.stratify_key is not None
            values = cfg.strata if keyed else ("any",)
            counts = cfg.stratum_counts() if keyed else [n_prior]
            col = 0
            for value, rows, c in zip(values, self._strata(), counts, strict=True):
                if c and rows.size == 0:
                    raise EmptyBufferError(
                        f"the prior holds no transition with obs[{cfg.stratify_key!r}] == {value}, but each batch "
                        f"takes {c}; record demonstrations of it or set SamplerConfig.strata_weights"
                    )
                if c:
                    prior_idx[:, col : col + c] = rows[self.rng.integers(0, rows.size, (n_batches, c))]
                col += c
        online_idx = np.zeros((n_batches, n_online), np.int64)
        if n_online:
            if self.online is None or len(self.online) == 0:
                raise EmptyBufferError(
                    f"the batch takes {n_online} online rows but the online buffer is empty; collect "
                    "transitions first (or set SamplerConfig.prior_fraction=1.0)"
                )
            online_idx = self.rng.integers(0, len(self.online), (n_batches, n_online))
        recovery_idx = np.zeros((n_batches, n_recovery), np.int64)
        if n_recovery:  # drawn after the others: a run without recovery draws exactly as before
            recovery_idx = self.rng.integers(0, len(self.recovery), (n_batches, n_recovery))  # type: ignore[arg-type]
        return prior_idx, online_idx, recovery_idx

    def sample(self, n_batches: int = 1) -> dict[str, Any]:
        """G batches stacked on a leading axis: every array is (G, batch_size, ...)."""
        prior_idx, online_idx, recovery_idx = self.sample_indices(n_batches)
        parts, sources = [], []
        for source, (buf, idx) in enumerate(
            ((self.prior, prior_idx), (self.online, online_idx), (self.recovery, recovery_idx))
        ):
            if idx.shape[1]:
                parts.append(buf.gather(idx))  # type: ignore[union-attr]
                sources.append(np.full(idx.shape, source, np.int8))
        batch = _concat(parts)
        batch["source"] = np.concatenate(sources, axis=1)
        return batch

    def sizes(self) -> dict[str, int]:
        return {
            "prior_size": 0 if self.prior is None else len(self.prior),
            "online_size": 0 if self.online is None else len(self.online),
            **({"recovery_size": len(self.recovery)} if self.recovery is not None else {}),
        }

    def state_dict(self) -> dict[str, str]:
        return {"rng": json.dumps(self.rng.bit_generator.state)}

    def load_state_dict(self, state: dict[str, str]) -> None:
        self.rng.bit_generator.state = json.loads(state["rng"])


def _concat(parts: list[dict[str, Any]]) -> dict[str, Any]:
    if len(parts) == 1:
        return parts[0]
    out: dict[str, Any] = {}
    for k, v in parts[0].items():
        if isinstance(v, dict):
            out[k] = {kk: np.concatenate([p[k][kk] for p in parts], axis=1) for kk in v}
        else:
            out[k] = np.concatenate([p[k] for p in parts], axis=1)
    return out
