"""Diagnostics of the tracker: per-configuration errors against the truth, the summary table and plots.

Pure functions over poses and results; the loop that renders the validation set is
``tracker/synth/diagnose.py``. Error definitions (the same as the seed's, at the target port):

* ``pos_err_mm``: distance between the estimated and true port frame origins;
* ``yaw_err_deg``: difference of the port x axis's heading in the world xy plane (about world z);
* ``rot_err_deg``: the whole rotation difference (angle of ``R_est^T R_true``);
* a *wrong-port pick*: the estimated target port origin is nearer to another port's true origin than to the
  target's (the seed's nearest-target check); a target the tracker did not find counts as *missing*.

With the depth ICP refinement (``--icp``) each record holds an ``icp`` part with the same fields for the
refined estimate (its ``latency_ms`` is the ICP step's); ``icp_summary`` and ``comparison_rows`` put the
two side by side.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

import numpy as np
from numpy.typing import NDArray

from insertkit.atomic import atomic_write
from insertkit.transforms import Mat4, pose_to_dict, so3_log

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def pose_errors(est: Mat4, true: Mat4) -> dict[str, float]:
    def heading(T: Mat4) -> float:
        return float(np.arctan2(T[1, 0], T[0, 0]))

    dyaw = (heading(est) - heading(true) + np.pi) % (2 * np.pi) - np.pi
    return {
        "pos_err_mm": float(np.linalg.norm(est[:3, 3] - true[:3, 3]) * 1e3),
        "yaw_err_deg": float(abs(np.rad2deg(dyaw))),
        "rot_err_deg": float(np.rad2deg(np.linalg.norm(so3_log(est[:3, :3].T @ true[:3, :3])))),
    }


def wrong_port(est: Mat4, target: tuple[str, str], true_ports: Mapping[tuple[str, str], Mat4]) -> bool:
    d = {k: np.linalg.norm(est[:3, 3] - T[:3, 3]) for k, T in true_ports.items()}
    return min(d, key=lambda k: d[k]) != tuple(target)


def estimate_fields(
    est: Mat4, true: Mat4, target: tuple[str, str], true_ports: Mapping[tuple[str, str], Mat4]
) -> dict:
    """A record's fields for an estimated target port: the pose, its errors and the wrong-port check."""
    return {
        "est_world_T_port": pose_to_dict(est),
        **pose_errors(est, true),
        "wrong_port": wrong_port(est, target, true_ports),
    }


def _stats(x: Sequence[float]) -> dict[str, float]:
    a = np.asarray([v for v in x if v is not None and np.isfinite(v)], float)
    if not len(a):
        return {"median": float("nan"), "p90": float("nan"), "max": float("nan"), "n": 0}
    return {
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
        "n": len(a),
    }


def summarize(configs: Sequence[dict]) -> dict:
    found = [c for c in configs if c["est_world_T_port"] is not None]
    lat_all = [v for c in configs for v in c["latency_ms"]]
    lat_first = [c["latency_ms"][0] for c in configs if c["latency_ms"]]
    lat_rest = [v for c in configs for v in c["latency_ms"][1:]]
    return {
        "n": len(configs),
        "found": len(found),
        "missing": len(configs) - len(found),
        "wrong_port": sum(1 for c in found if c["wrong_port"]),
        "pos_err_mm": _stats([c["pos_err_mm"] for c in found]),
        "yaw_err_deg": _stats([c["yaw_err_deg"] for c in found]),
        "rot_err_deg": _stats([c["rot_err_deg"] for c in found]),
        "latency_ms": _stats(lat_all),
        "latency_first_ms": _stats(lat_first),
        "latency_later_ms": _stats(lat_rest),
        "degraded_updates": sum(c.get("degraded_updates", 0) for c in configs),
    }


def summary_rows(summary: dict) -> list[tuple[str, str, str]]:
    """(quantity, median, p90) rows for a table."""
    rows = []
    for key, label in (
        ("pos_err_mm", "position error (mm)"),
        ("yaw_err_deg", "yaw error (deg)"),
        ("rot_err_deg", "rotation error (deg)"),
        ("latency_ms", "latency per update (ms)"),
        ("latency_first_ms", "  first update (ms)"),
        ("latency_later_ms", "  later updates (ms)"),
    ):
        s = summary[key]
        rows.append((label, f"{s['median']:.4f}", f"{s['p90']:.4f}"))
    return rows


def icp_summary(configs: Sequence[dict]) -> dict:
    """The summary of the ICP-refined estimates (``latency_ms``: the ICP step) and what the gates did:
    ``status`` counts over the configurations the tracker found (``applied`` or the gate that failed)."""
    refined = [c["icp"] for c in configs]
    status: dict[str, int] = {}
    for c in refined:
        if c["report"] is not None:
            status[c["report"]["status"]] = status.get(c["report"]["status"], 0) + 1
    return {**summarize(refined), "status": status}


def comparison_rows(tracker: dict, icp: dict) -> list[tuple[str, str, str, str, str]]:
    """(quantity, tracker median, tracker p90, tracker + ICP median, p90) rows for a table."""

    def cells(s: dict) -> tuple[str, str]:
        return f"{s['median']:.4f}", f"{s['p90']:.4f}"

    rows = [
        (label, *cells(tracker[key]), *cells(icp[key]))
        for key, label in (
            ("pos_err_mm", "position error (mm)"),
            ("yaw_err_deg", "yaw error (deg)"),
            ("rot_err_deg", "rotation error (deg)"),
        )
    ]
    rows.append(("tracker update (ms)", *cells(tracker["latency_ms"]), "", ""))
    rows.append(("ICP step (ms)", "", "", *cells(icp["latency_ms"])))
    return rows


def save_histograms(configs: Sequence[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    found = [c for c in configs if c["est_world_T_port"] is not None]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, key, label in (
        (axes[0], "pos_err_mm", "position error (mm)"),
        (axes[1], "yaw_err_deg", "yaw error (deg)"),
    ):
        v = np.array([c[key] for c in found])
        ax.hist(v, bins=30, color="#3a6ea5")
        if len(v):
            for q, ls in ((50, "-"), (90, "--")):
                ax.axvline(
                    np.percentile(v, q), color="k", ls=ls, lw=1, label=f"p{q} {np.percentile(v, q):.3f}"
                )
            ax.legend(fontsize=8)
        ax.set_xlabel(label)
        ax.set_ylabel("configurations")
    lat = np.array([v for c in configs for v in c["latency_ms"]])
    axes[2].hist(lat, bins=30, color="#a5673a")
    axes[2].set_xlabel("latency per update (ms)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save_fig(fig, path)


def save_overlay(
    image: NDArray[np.uint8],
    detected: NDArray[np.float64],
    true: NDArray[np.float64],
    path: Path,
    title: str,
    crop: tuple[int, int, int, int] | None = None,
) -> Path:
    """Wrist image with detected (x) and true (o) keypoints; ``crop`` = (x0, y0, x1, y1) zooms in."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 6.2))
    ax.imshow(image)
    if len(true):
        ax.scatter(
            true[:, 0], true[:, 1], s=40, facecolors="none", edgecolors="lime", lw=1.2, label="true (CAD)"
        )
    if len(detected):
        ax.scatter(detected[:, 0], detected[:, 1], s=30, marker="x", c="red", lw=1.0, label="detected")
    if crop is not None:
        ax.set_xlim(crop[0], crop[2])
        ax.set_ylim(crop[3], crop[1])
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(title, fontsize=9)
    ax.axis("off")
    fig.tight_layout()
    return _save_fig(fig, path)


def _save_fig(fig: Figure, path: Path) -> Path:
    import matplotlib.pyplot as plt

    def write(f: BinaryIO):
        fig.savefig(f, format="png", dpi=110)

    atomic_write(path, write)
    plt.close(fig)
    return path


__all__ = [
    "comparison_rows",
    "estimate_fields",
    "icp_summary",
    "pose_errors",
    "save_histograms",
    "save_overlay",
    "summarize",
    "summary_rows",
    "wrong_port",
]
