"""Tracker settings: the priors (from the board's randomization limits) and the solver's thresholds."""

from __future__ import annotations

import math
from dataclasses import dataclass

from insertkit.board.config import (
    BOARD_X_RANGE,
    BOARD_Y_RANGE,
    BOARD_YAW_RANGE,
    BOARD_Z,
    ENGINE_SAMPLE_LIMITS,
    NIC_YAW_LIMIT,
    BoardLimits,
    accepted_limits,
)


@dataclass(frozen=True)
class TrackerConfig:
    # --- priors (what is known before any image) -------------------------------------------------
    board_x_range: tuple[float, float] = BOARD_X_RANGE  # m, world; uniform range -> a soft prior
    board_y_range: tuple[float, float] = BOARD_Y_RANGE
    board_yaw_range: tuple[float, float] = BOARD_YAW_RANGE  # rad
    board_z: float = BOARD_Z  # the table top; the board lies flat on it
    board_z_sigma: float = 1e-4  # m: tight (eval varies x, y, yaw only)
    board_tilt_sigma: float = 1e-4  # rad, roll and pitch
    # Rail translations: the range the engine really clamps to or the file declares (the hull).
    limits: BoardLimits = accepted_limits(ENGINE_SAMPLE_LIMITS)
    nic_yaw_limit: float = NIC_YAW_LIMIT
    sc_yaw_sigma: float = 0.1  # rad; eval keeps SC yaw 0, the engine's sample uses 0.1
    cad_sigma: float = 1e-5  # m and rad: how far a part may sit off its rail placement (CAD tolerance)
    # --- measurement model ----------------------------------------------------------------------
    robust: str = "huber"  # huber | cauchy | tukey | none
    robust_k: float = 1.345  # in whitened units (sigmas)
    # --- association ----------------------------------------------------------------------------
    plane_gate: float = 0.004  # m: a lifted detection this close to a model point supports it
    rail_gate: float = 0.008  # m: a component this far off its rail's line is not on it
    limit_margin: float = 0.005  # m beyond the translation limits still accepted (then clamped by prior)
    yaw_margin: float = math.radians(3.0)
    hough_bin: float = 0.002  # m
    hough_yaw_step: float = math.radians(0.5)
    hough_margin: float = 0.03  # m beyond the board's x/y range searched
    min_instance_support: int = 6  # detections (all views) that make a component instance
    min_instance_types: int = 3
    ransac_pairs: int = 300
    # A rival board hypothesis within this many explained detections of the best one, that puts another
    # part on the target's rail, makes the first frame ambiguous: the tracker answers nothing rather than
    # risk a neighbour (the next frame, e.g. from another pose, tries again).
    ambiguity_margin: float = 3.0
    missing_weight: float = 1.0  # score cost of a board feature predicted in plain view but not detected
    pixel_gate_sigma: float = 8.0  # re-association gate, in detector sigmas...
    pixel_gate_min: float = 4.0  # ...but at least this many pixels
    outlier_sigma: float = 6.0  # after the fit, residuals beyond this many sigmas are dropped
    # --- solver ---------------------------------------------------------------------------------
    lm_max_iterations: int = 30
    lm_relative_tol: float = 1e-6  # relative error decrease at which Levenberg-Marquardt stops
    # The first fit of a cold start only seeds the re-association by projection (whose fits stop at
    # lm_relative_tol), so it may stop early: on 40 first frames 1e-3 moved the target port < 0.1 um and
    # 9 urad and saved ~40% of the LM time; 1e-2 moved it 21 um (a different association).
    seed_fit_relative_tol: float = 1e-3
    reassociate_rounds: int = 2
    isam_relinearize_threshold: float = 1e-5
    # Extra iSAM2 iterations per later frame. 1 (was 2) and lm_relative_tol 1e-6 (was 1e-10): errors
    # within 0.002 deg / 0.001 mm on held-out configurations (docs/experiments/2026-12-15-tracker-measured.md), ~2 ms less.
    isam_extra_updates: int = 1
    window_frames: int = 0  # 0: keep every frame's factors (iSAM2); >0: a sliding batch of N frames


__all__ = ["TrackerConfig"]
