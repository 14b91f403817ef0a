"""The solver: a batch Levenberg-Marquardt fit for the first frame, iSAM2 for the later ones, and the QR
factorization each falls back to where Cholesky finds the system nearly singular."""

from __future__ import annotations

import gtsam

from insertkit.tracker.config import TrackerConfig


def lm(
    structure: gtsam.NonlinearFactorGraph,
    projections: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    config: TrackerConfig,
    relative_tol: float | None = None,
) -> gtsam.Values:
    """Levenberg-Marquardt over the structure (priors, rail constraints) and one round's projections."""
    graph = gtsam.NonlinearFactorGraph(structure)
    graph.push_back(projections)
    return optimize(graph, values, config, relative_tol)


def optimize(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    config: TrackerConfig,
    relative_tol: float | None = None,
) -> gtsam.Values:
    """Levenberg-Marquardt with Cholesky, or QR where Cholesky finds the system nearly singular; it
    stops at ``relative_tol`` (default: the config's ``lm_relative_tol``)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(config.lm_max_iterations)
    params.setRelativeErrorTol(config.lm_relative_tol if relative_tol is None else relative_tol)
    params.setAbsoluteErrorTol(1e-12)
    try:
        return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    except RuntimeError:
        params.setLinearSolverType("MULTIFRONTAL_QR")
        return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def new_isam(config: TrackerConfig, qr: bool = False) -> gtsam.ISAM2:
    """iSAM2 with Cholesky (fast) or QR factorization. The CAD constraints are 10 um tight while a
    part seen only in the coarse pass is weakly measured; that dynamic range can defeat Cholesky's
    pivot check, and QR (slower) then solves the same system."""
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(config.isam_relinearize_threshold)
    params.relinearizeSkip = 1
    if qr:
        params.setFactorization("QR")
    return gtsam.ISAM2(params)


def seeded_isam(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, config: TrackerConfig
) -> gtsam.ISAM2:
    """iSAM2 holding ``graph`` at ``values`` (the first frame's fit): Cholesky, or QR where Cholesky met a
    nearly singular pivot (a weakly seen part)."""
    isam = new_isam(config)
    try:
        isam.update(graph, values)
    except RuntimeError:
        isam = new_isam(config, qr=True)
        isam.update(graph, values)
    return isam


def rebuilt_isam(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, config: TrackerConfig
) -> gtsam.ISAM2:
    """A fresh iSAM2 (QR) seeded by Levenberg-Marquardt over all factors so far: after an ill-conditioned
    increment."""
    values = optimize(graph, values, config)
    isam = new_isam(config, qr=True)
    isam.update(graph, values)
    return isam
