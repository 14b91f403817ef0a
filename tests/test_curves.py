"""The learning-curve figure: success rate over env steps, intervention steps per episode, trailing means."""

import csv

import numpy as np
import pytest

from insertkit.lastmile.training.curves import curves_figure, plot_curves, read_csv, rolling_mean


def _write(path, rows):
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _run(tmp_path):
    seated = [1, 1, 0, 1, 0, 0, 1, 1]
    inter = [0, 1, 0, 0, 1, 0, 0, 0]
    _write(
        tmp_path / "episodes.csv",
        [
            {
                "index": i,
                "insertion": "correct" if s else "none",
                "tier3": 75.0 if s else 20.0,
                "intervened": str(bool(v)),
                "intervention_steps": 40 * v + 3 * i * v,
                "env_steps": 100 * (i + 1),
                "alpha": 0.01,
            }
            for i, (s, v) in enumerate(zip(seated, inter, strict=True))
        ],
    )
    _write(
        tmp_path / "learner.csv",
        [
            {"episode": i, "env_steps": 100 * (i + 1), "q_mean": q, "target_q_mean": q}
            for i, q in enumerate([3, 5, 4])
        ],
    )
    _write(
        tmp_path / "selection.csv",
        [
            {"episode": 0, "env_steps": 0, "full": 16, "n": 20},
            {"episode": 4, "env_steps": 500, "full": 13, "n": 20},
        ],
    )
    return seated, inter


def test_rolling_mean_counts_only_the_points_that_exist():
    assert rolling_mean(np.array([1, 1, 0, 1]), 2).tolist() == [1.0, 1.0, 0.5, 0.5]
    assert rolling_mean(np.array([4.0, 2.0, 0.0]), 10).tolist() == [4.0, 3.0, 2.0]


def test_the_figure_shows_success_rate_and_intervention_steps_from_the_run_logs(tmp_path):
    seated, inter = _run(tmp_path)
    assert plot_curves(tmp_path) == tmp_path / "curves.png" and (tmp_path / "curves.png").stat().st_size > 0
    fig = curves_figure(
        read_csv(tmp_path / "episodes.csv"),
        read_csv(tmp_path / "learner.csv"),
        read_csv(tmp_path / "selection.csv"),
    )
    axes = {ax.get_title(): ax for ax in fig.axes}
    assert {"success rate", "intervention steps per episode", "episode Tier 3", "critic value"} <= set(axes)
    bars = [p.get_height() for p in axes["intervention steps per episode"].patches]
    assert bars == [40 * v + 3 * i * v for i, v in enumerate(inter)]
    success = axes["success rate"]
    own = np.array([s for s, v in zip(seated, inter, strict=True) if not v], float)
    assert success.lines[0].get_ydata() == pytest.approx(rolling_mean(own, len(own)))
    held_out = success.containers[0].lines[0].get_ydata()  # the checkpoint points, full / n
    assert held_out == pytest.approx([0.8, 0.65])
