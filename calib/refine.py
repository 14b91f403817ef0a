"""The joint refinement: one GTSAM factor graph over all cameras and captures that minimizes reprojection
error for each camera's intrinsics (fx fy s cx cy and its distortion model's terms, a vector variable:
plumb_bob is GTSAM's Cal3DS2 9-vector, k3 and rational add terms; skew held at 0), each camera's tool_T_cam and the board's
base_T_target, with a robust (Huber) loss per corner, then marginal covariances.

One factor per (camera, view) image holds all that image's corners (a GTSAM CustomFactor with vectorized,
analytic Jacobians from `projection.py`). The Huber loss is applied per corner inside it: each corner's
whitened 2-vector e is returned as sqrt(2 rho(|e|)) e / |e|, so the factor's error is exactly the sum of
Huber losses and its Jacobian is that of this square-rooted cost. Corner noise sigma is estimated per
camera from the residuals (robustly) and the solve is repeated with it, so the covariances are scaled
by the data.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import cast

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.detect import Detection
from insertkit.calib.errors import DegenerateDataError
from insertkit.calib.intrinsics import robust_sigma
from insertkit.calib.projection import project_chain
from insertkit.transforms import Mat4

HUBER_K = 2.5  # in whitened units (sigmas) of a corner's 2-D residual norm
_SKEW = 2  # index of the skew in Cal3DS2's 9-vector
RATIONAL_K = (5, 6, 9, 10, 11, 12)  # k1 k2 k3 k4 k5 k6 in the rational calibration vector
RATIONAL_PRIOR_SIGMA = 10.0  # real lenses' rational terms are O(0.1-3); this only bounds the null direction


@dataclass
class CameraProblem:
    name: str
    image_size: tuple[int, int]
    detections: list[Detection]
    cal9: NDArray[np.float64]  # initial fx fy s cx cy *dist (9, 10 or 13 entries: projection.cal_vector)
    tool_T_cam: Mat4  # initial
    sigma_px: float  # initial corner noise (per axis)
    # free: estimated; fixed: held at cal9; prior: estimated with a Gaussian prior at cal9 of these
    # 1-sigmas (as long as cal9, same order; the skew's entry is ignored)
    intrinsics: str = "free"
    prior_sigma: NDArray[np.float64] | None = None

    @property
    def free_cal(self) -> bool:
        return self.intrinsics != "fixed"


@dataclass
class ImageResidual:
    camera: str
    view_id: str
    ids: NDArray[np.int32]
    image_points: NDArray[np.float64]
    residual: NDArray[np.float64]  # (N, 2) projected - measured, px
    weight: NDArray[np.float64]  # (N,) Huber weight in (0, 1]; < 1 = down-weighted

    @property
    def rms_px(self) -> float:
        return float(np.sqrt((self.residual**2).sum(1).mean()))


@dataclass
class RefineResult:
    cal9: dict[str, NDArray[np.float64]]
    tool_T_cam: dict[str, Mat4]
    base_T_target: Mat4
    sigma_px: dict[str, float]
    # per camera, joint covariance of [cal9 (len); tool_T_cam tangent (6, [rot rad; trans m], camera frame)]
    covariance: dict[str, NDArray[np.float64]]
    base_T_target_cov: NDArray[np.float64]  # 6x6, [rot; trans], target frame
    residuals: list[ImageResidual] = field(default_factory=list)
    iterations: int = 0
    initial_cost: float = 0.0
    final_cost: float = 0.0
    converged: bool = True  # every Levenberg-Marquardt solve stopped on its tolerances, not the cap


def _keys(cameras: list[str]) -> tuple[dict[str, int], dict[str, int], int]:
    kK = {c: gtsam.symbol("k", i) for i, c in enumerate(cameras)}
    kX = {c: gtsam.symbol("x", i) for i, c in enumerate(cameras)}
    return kK, kX, gtsam.symbol("b", 0)


def _robustify(e: NDArray[np.float64], k: float) -> tuple[NDArray, NDArray, NDArray]:
    """Scale s and its derivative ds/dn per corner so that |s e|^2 / 2 = huber(|e|)."""
    n = np.linalg.norm(e, axis=1)
    s = np.ones_like(n)
    ds = np.zeros_like(n)
    out = n > k
    if out.any():
        no = n[out]
        root = np.sqrt(2 * k * no - k * k)
        s[out] = root / no
        ds[out] = k / (root * no) - root / (no * no)
    return n, s, ds


def _image_factor(
    keys: tuple[int | None, int | None, int | None],
    constants: tuple,
    base_T_tcp: Mat4,
    det: Detection,
    sigma: float,
    huber_k: float,
) -> gtsam.CustomFactor:
    """The factor of one image over (calibration, tool_T_cam, base_T_target); a slot whose key is None
    is held at the matching entry of `constants` (a calibration vector or a 4x4 pose)."""
    P, uv_meas = det.object_points, det.image_points
    n_pts = len(P)
    free = [i for i, k in enumerate(keys) if k is not None]

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list | None) -> NDArray:
        cal9 = values.atVector(keys[0]) if keys[0] is not None else constants[0]
        X = values.atPose3(keys[1]).matrix() if keys[1] is not None else constants[1]
        B = values.atPose3(keys[2]).matrix() if keys[2] is not None else constants[2]
        cp = project_chain(cal9, X, B, base_T_tcp, P, jacobians is not None)
        e = (cp.uv - uv_meas) / sigma
        behind = cp.depth <= 0
        e[behind] = 10 * huber_k  # a constant large error, no gradient (cheirality)
        n, s, ds = _robustify(e, huber_k)
        r = (e * s[:, None]).reshape(-1)
        if jacobians is not None:
            blocks = (cp.d_cal, cp.d_tool_T_cam, cp.d_base_T_target)
            for out_slot, slot in enumerate(free):
                J = cast(NDArray[np.float64], blocks[slot]) / sigma  # all three, with jacobians
                if slot == 0:
                    J[:, :, _SKEW] = 0.0  # skew is not a free parameter
                J[behind] = 0.0
                Jr = s[:, None, None] * J
                m = ds != 0  # down-weighted corners: the derivative of the scale along e
                if m.any():
                    ee = e[m]
                    Jr[m] += (ds[m] / n[m])[:, None, None] * np.einsum("ni,nj,njk->nik", ee, ee, J[m])
                jacobians[out_slot] = Jr.reshape(2 * n_pts, -1)
        return r

    return gtsam.CustomFactor(
        gtsam.noiseModel.Unit.Create(2 * n_pts), [cast(int, keys[i]) for i in free], error
    )


def _graph(
    problems: list[CameraProblem],
    base_T_tcp: dict[str, Mat4],
    sigmas: dict[str, float],
    huber_k: float,
    values: gtsam.Values,
):
    kK, kX, kB = _keys([p.name for p in problems])
    graph = gtsam.NonlinearFactorGraph()
    for p in problems:
        keys = (kK[p.name] if p.free_cal else None, kX[p.name], kB)
        consts = (None if p.free_cal else p.cal9, None, None)
        for d in p.detections:
            graph.add(_image_factor(keys, consts, base_T_tcp[d.view_id], d, sigmas[p.name], huber_k))
        if not p.free_cal:
            continue
        # skew is held at 0 (its column is zeroed above); without a stated prior this one only keeps the
        # system full rank
        if p.intrinsics == "prior":
            cal = p.cal9.copy()
            sig = np.asarray(p.prior_sigma, dtype=float).copy()
        else:
            cal = values.atVector(kK[p.name]).copy()
            sig = np.full(len(cal), 1e6)
            if len(cal) == len(RATIONAL_K) + 7:
                # the rational model's k1-k3 over k4-k6 is unchanged when both grow together: a near-null
                # direction (OpenCV's own fit drifts to coefficients ~1e3) that a weak zero prior removes
                cal[list(RATIONAL_K)] = 0.0
                sig[list(RATIONAL_K)] = RATIONAL_PRIOR_SIGMA
        cal[_SKEW] = 0.0
        sig[_SKEW] = 1e-3
        graph.add(gtsam.PriorFactorVector(kK[p.name], cal, gtsam.noiseModel.Diagonal.Sigmas(sig)))
    return graph


def refine(
    problems: list[CameraProblem],
    base_T_tcp: dict[str, Mat4],
    base_T_target: Mat4,
    huber_k: float = HUBER_K,
    sigma_rounds: int = 2,
    max_iterations: int = 100,
) -> RefineResult:
    names = [p.name for p in problems]
    kK, kX, kB = _keys(names)
    values = gtsam.Values()
    for p in problems:
        cal = p.cal9.copy()
        cal[_SKEW] = 0.0
        if p.free_cal:
            values.insert(kK[p.name], cal)  # a Vector: Cal3DS2's retraction too, for any model
        values.insert(kX[p.name], gtsam.Pose3(p.tool_T_cam))
    values.insert(kB, gtsam.Pose3(base_T_target))
    sigmas = {p.name: max(p.sigma_px, 1e-3) for p in problems}
    iterations, initial_cost, converged = 0, None, True
    for _ in range(max(1, sigma_rounds)):
        graph = _graph(problems, base_T_tcp, sigmas, huber_k, values)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        params.setRelativeErrorTol(1e-10)
        params.setAbsoluteErrorTol(1e-12)
        opt = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        if initial_cost is None:
            initial_cost = graph.error(values)
        try:
            values = opt.optimize()
        except RuntimeError as exc:
            raise DegenerateDataError(
                f"the joint refinement is under-constrained ({exc.__class__.__name__}); capture views with "
                "more rotation (tilts up to ~45 deg about different axes) and the board filling the image"
            ) from None
        iterations += opt.iterations()
        converged = converged and opt.iterations() < max_iterations
        residuals = _residuals(problems, base_T_tcp, values, sigmas, huber_k)
        sigmas = {
            c: max(
                robust_sigma(
                    np.concatenate([np.linalg.norm(r.residual, axis=1) for r in residuals if r.camera == c])
                ),
                1e-3,
            )
            for c in names
        }
    graph = _graph(problems, base_T_tcp, sigmas, huber_k, values)
    final_cost = graph.error(values)
    try:
        block = _covariance_blocks(graph, values)
        cov = {}
        for p in problems:
            c = p.name
            if not p.free_cal:  # held intrinsics carry no variance of their own here
                m = len(p.cal9)
                cov[c] = np.zeros((m + 6, m + 6))
                cov[c][m:, m:] = block(kX[c], kX[c])
                continue
            cov[c] = np.block(
                [
                    [block(kK[c], kK[c]), block(kK[c], kX[c])],
                    [block(kX[c], kK[c]), block(kX[c], kX[c])],
                ]
            )
        cov_b = block(kB, kB)
    except RuntimeError as exc:
        raise DegenerateDataError(
            f"marginal covariances failed ({exc.__class__.__name__}): the data leave some parameter "
            "unconstrained; capture more varied views"
        ) from None
    residuals = _residuals(problems, base_T_tcp, values, sigmas, huber_k)
    assert initial_cost is not None  # set in the first round
    return RefineResult(
        cal9={p.name: _cal(p, values, kK) for p in problems},
        tool_T_cam={c: values.atPose3(kX[c]).matrix().copy() for c in names},
        base_T_target=values.atPose3(kB).matrix().copy(),
        sigma_px=sigmas,
        covariance=cov,
        base_T_target_cov=np.asarray(cov_b),
        residuals=residuals,
        iterations=iterations,
        initial_cost=float(initial_cost),
        final_cost=float(final_cost),
        converged=converged,
    )


def _covariance_blocks(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
) -> Callable[[int, int], NDArray[np.float64]]:
    """Covariance block (key a, key b) at `values`: GTSAM's Marginals, or, where its Cholesky calls a
    merely ill-conditioned system indeterminate (the rational model's terms span 1e12 of information),
    the inverse of the dense Hessian (the problem has a few dozen variables), if that is positive definite.
    Both are in the same tangent spaces."""
    try:
        marg = gtsam.Marginals(graph, values)
    except RuntimeError:
        keys = list(values.keys())
        order = gtsam.Ordering()
        for k in keys:
            order.push_back(k)
        H, _ = graph.linearize(values).hessian(order)
        d = np.sqrt(np.diag(H))
        if not (d > 0).all() or np.linalg.eigvalsh(H / d[:, None] / d[None, :])[0] < 1e-14:
            raise
        C = cast(NDArray[np.float64], np.linalg.inv(H))
        dims = values.dims()
        start = np.cumsum([0, *(dims[k] for k in keys)])
        at = {k: slice(start[i], start[i + 1]) for i, k in enumerate(keys)}
        return lambda a, b: C[at[a], at[b]]
    return lambda a, b: (
        marg.marginalCovariance(a)
        if a == b
        else marg.jointMarginalCovariance(gtsam.KeyVector([a, b])).at(a, b)
    )


def _cal(p: CameraProblem, values: gtsam.Values, kK: dict[str, int]) -> NDArray[np.float64]:
    if not p.free_cal:
        cal = p.cal9.copy()
        cal[_SKEW] = 0.0
        return cal
    return values.atVector(kK[p.name]).copy()


def _residuals(
    problems: list[CameraProblem],
    base_T_tcp: dict[str, Mat4],
    values: gtsam.Values,
    sigmas: dict[str, float],
    huber_k: float,
) -> list[ImageResidual]:
    kK, kX, kB = _keys([p.name for p in problems])
    B = values.atPose3(kB).matrix()
    out = []
    for p in problems:
        cal9 = _cal(p, values, kK)
        X = values.atPose3(kX[p.name]).matrix()
        for d in p.detections:
            r = project_chain(cal9, X, B, base_T_tcp[d.view_id], d.object_points).uv - d.image_points
            n = np.linalg.norm(r, axis=1) / sigmas[p.name]
            w = np.where(n > huber_k, huber_k / np.maximum(n, 1e-12), 1.0)
            out.append(ImageResidual(p.name, d.view_id, d.ids, d.image_points, r, w))
    return out


def solve_board_and_mounts(
    problems: list[CameraProblem],
    base_T_tcp: dict[str, Mat4],
    base_T_target: Mat4,
    free_mounts: bool,
    huber_k: float = HUBER_K,
) -> tuple[Mat4, dict[str, Mat4], dict[str, NDArray[np.float64]], list[ImageResidual]]:
    """Re-score a deployed calibration: intrinsics held; base_T_target (and, with `free_mounts`, each
    tool_T_cam) re-estimated. Returns the board pose, the mounts, their 6x6 covariances (empty when
    held) and the residuals."""
    names = [p.name for p in problems]
    _, kX, kB = _keys(names)
    values = gtsam.Values()
    values.insert(kB, gtsam.Pose3(base_T_target))
    graph = gtsam.NonlinearFactorGraph()
    for p in problems:
        if free_mounts:
            values.insert(kX[p.name], gtsam.Pose3(p.tool_T_cam))
        keys = (None, kX[p.name] if free_mounts else None, kB)
        consts = (p.cal9, p.tool_T_cam, None)
        for d in p.detections:
            graph.add(_image_factor(keys, consts, base_T_tcp[d.view_id], d, p.sigma_px, huber_k))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-10)
    try:
        values = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        marg = gtsam.Marginals(graph, values)
        covs = {c: marg.marginalCovariance(kX[c]) for c in names} if free_mounts else {}
    except RuntimeError as exc:
        raise DegenerateDataError(
            f"the check captures do not constrain the camera mounts ({exc.__class__.__name__}); use views "
            "with different tilts"
        ) from None
    mounts = (
        {c: values.atPose3(kX[c]).matrix().copy() for c in names}
        if free_mounts
        else {p.name: p.tool_T_cam for p in problems}
    )
    B = values.atPose3(kB).matrix().copy()
    residuals = []
    for p in problems:
        for d in p.detections:
            r = (
                project_chain(p.cal9, mounts[p.name], B, base_T_tcp[d.view_id], d.object_points).uv
                - d.image_points
            )
            n = np.linalg.norm(r, axis=1) / p.sigma_px
            w = np.where(n > huber_k, huber_k / np.maximum(n, 1e-12), 1.0)
            residuals.append(ImageResidual(p.name, d.view_id, d.ids, d.image_points, r, w))
    return B, mounts, covs, residuals
