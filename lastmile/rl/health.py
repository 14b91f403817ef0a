"""Learner health: the warning that mean Q has peaked and is falling, the signature of an online run that
is coming apart (docs/train.md: a 3062-step run whose mean Q peaked near 870 steps and fell while its
actor stopped seating).

`q_peak` is a pure function of a Q series; `QPeakMonitor` feeds it one value per episode and warns once
per peak (again only after a new, higher peak).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class QPeakConfig:
    # One point per episode, and an episode's mean Q already averages its thousands of updates, so a
    # short window suffices; 10 and 5 needed 15 episodes and never fired on a 14-episode run that collapsed.
    window: int = 3  # points of the moving average the peak is judged on
    drop: float = 0.15  # fall below the smoothed peak, as a fraction of its magnitude, that warns
    min_after: int = 3  # smoothed points past the peak before it counts (a peak at the end is not one)

    def __post_init__(self) -> None:
        if self.window < 1 or self.min_after < 1:
            raise ValueError("QPeakConfig.window and min_after must be >= 1")
        if not (np.isfinite(self.drop) and self.drop > 0):
            raise ValueError(f"QPeakConfig.drop must be finite and > 0, got {self.drop}")


@dataclass(frozen=True)
class QPeak:
    index: int  # position in the series of the smoothed peak's last point
    peak: float  # the smoothed peak
    now: float  # the smoothed value at the series' end
    drop_fraction: float  # (peak - now) / |peak|

    def message(self, unit: str = "point") -> str:
        return (
            f"mean Q peaked at {self.peak:.2f} ({unit} {self.index}) and fell to {self.now:.2f} "
            f"(-{100 * self.drop_fraction:.0f} %): online learning may be coming apart; keep the held-out "
            "best checkpoint (deploy_best), not the last"
        )


def q_peak(series: Sequence[float], config: QPeakConfig = QPeakConfig()) -> QPeak | None:
    """The smoothed series' peak if it lies `min_after` points back and the series has since fallen more
    than `drop` of its magnitude below it; None otherwise (rising, flat, noisy within the band)."""
    q = np.asarray([v for v in series if np.isfinite(v)], float)
    w = config.window
    if q.size < w + config.min_after:
        return None
    smooth = np.convolve(q, np.ones(w) / w, mode="valid")
    i = int(np.argmax(smooth))
    if smooth.size - 1 - i < config.min_after:
        return None
    peak, now = float(smooth[i]), float(smooth[-1])
    fall = (peak - now) / max(abs(peak), 1e-9)
    if fall <= config.drop:
        return None
    return QPeak(i + w - 1, peak, now, fall)


class QPeakMonitor:
    """Feed one mean Q per episode; `update` returns a `QPeak` the first time a peak has fallen away."""

    def __init__(self, config: QPeakConfig = QPeakConfig()) -> None:
        self.config = config
        self.series: list[float] = []
        self.warned_peak: float | None = None

    def update(self, q_mean: float) -> QPeak | None:
        self.series.append(float(q_mean))
        found = q_peak(self.series, self.config)
        if found is None or (self.warned_peak is not None and found.peak <= self.warned_peak):
            return None
        self.warned_peak = found.peak
        return found


__all__ = ["QPeak", "QPeakConfig", "QPeakMonitor", "q_peak"]
