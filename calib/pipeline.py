"""The whole calibration of a capture set: detection -> per-camera intrinsics (estimated, or known from a
file) -> OpenCV hand-eye seeds -> joint GTSAM refinement -> camera models with covariances.
`calibrate run` and the benchmark call this.

Eye-to-hand cameras (fixed in the cell, the target on the tool) use the same seeds and factor with the
robot poses inverted: the chain cam_T_target = inv(base_T_cam) base_T_tcp tool_T_target is the
eye-in-hand chain inv(tool_T_cam) inv(base_T_tcp) base_T_target with base_T_tcp -> tcp_T_base,
tool_T_cam -> base_T_cam and base_T_target -> tool_T_target. Wrist and static cameras of one set are
solved as two groups (each shares its own target pose)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from insertkit.calib.camera import DISTORTION_TERMS, CameraModel
from insertkit.calib.captureset import CaptureSet, load_capture_set
from insertkit.calib.detect import MIN_CORNERS, Detections, detect_capture_set
from insertkit.calib.distortion import DistortionChoice, choose_distortion
from insertkit.calib.errors import CaptureSetError, DegenerateDataError, TooFewViewsError
from insertkit.calib.handeye import Seed, best_seed, mean_pose, opencv_seeds
from insertkit.calib.intrinsics import IntrinsicsResult, calibrate_intrinsics
from insertkit.calib.io import Calibration, CameraCovariance
from insertkit.calib.known_intrinsics import KnownIntrinsics
from insertkit.calib.projection import cal_vector
from insertkit.calib.refine import CameraProblem, RefineResult, refine
from insertkit.transforms import Mat4, inv

MIN_VIEWS = 8
RATIONAL_MAX_ITERATIONS = 1000  # per round of the refinement, when a camera has the rational model
DISTORTION_CHOICES = ("auto", *DISTORTION_TERMS)  # auto: the held-out winner (calib/distortion.py)


@dataclass
class CalibrationRun:
    capture: CaptureSet
    detections: Detections
    intrinsics: dict[str, IntrinsicsResult]
    seeds: dict[str, list[Seed]]
    refined: RefineResult  # the groups' results merged (residuals of every camera)
    calibration: Calibration
    known: dict[str, KnownIntrinsics] = field(default_factory=dict)
    min_corners: int = MIN_CORNERS
    # camera -> the held-out comparison of distortion models (with --distortion auto, or when asked)
    distortion_choices: dict[str, DistortionChoice] = field(default_factory=dict)


def _models(
    res: RefineResult, sizes: dict[str, tuple[int, int]], setup: dict[str, str]
) -> dict[str, CameraModel]:
    out = {}
    for c, cal in res.cal9.items():
        fx, fy, _, cx, cy = (float(v) for v in cal[:5])
        dist = tuple(float(v) for v in cal[5:])
        w, h = sizes[c]
        mount = "base" if setup.get(c) == "eye_to_hand" else "tool"
        out[c] = CameraModel(c, w, h, fx, fy, cx, cy, dist, res.tool_T_cam[c].copy(), mount)
    return out


def _drop_skew(cov: np.ndarray) -> np.ndarray:
    keep = [i for i in range(len(cov)) if i != 2]  # the skew is held at 0
    return cov[np.ix_(keep, keep)]


def run_calibration(
    capture: str | CaptureSet,
    cameras: tuple[str, ...] | None = None,
    min_views: int = MIN_VIEWS,
    min_corners: int = MIN_CORNERS,
    progress: Callable[[int], None] | None = None,
    known_intrinsics: dict[str, KnownIntrinsics] | None = None,
    distortion: str = "plumb_bob",
    compare_distortion: bool = False,
) -> CalibrationRun:
    """Calibrate the cameras of a capture set; `known_intrinsics` (camera -> intrinsics held fixed or
    used as a prior) replaces their estimation from the images. `distortion` is the lens model of the
    estimated cameras (a name of camera.DISTORTION_TERMS, or auto: each camera's held-out winner);
    `compare_distortion` runs that comparison for the report without changing the model."""
    if distortion not in DISTORTION_CHOICES:
        raise CaptureSetError(f"distortion {distortion!r}; use one of {', '.join(DISTORTION_CHOICES)}")
    cs = capture if isinstance(capture, CaptureSet) else load_capture_set(capture)
    cams = tuple(cameras) if cameras else cs.cameras
    unknown = [c for c in cams if c not in cs.cameras]
    if unknown:
        raise CaptureSetError(f"camera(s) {unknown} are not in {cs.root}; cameras there: {list(cs.cameras)}")
    if len(cs.views) < min_views:
        raise TooFewViewsError(
            f"{cs.root}: {len(cs.views)} capture(s) in poses.yaml, need at least {min_views} per camera"
        )
    dets = detect_capture_set(cs, min_corners, cams, progress)
    for c in cams:
        if dets.count(c) < min_views:
            skipped = [f"{s.view_id} ({s.reason})" for s in dets.skipped if s.camera == c]
            raise TooFewViewsError(
                f"camera {c!r}: board found in {dets.count(c)} of {len(cs.views)} views, need at least "
                f"{min_views}; skipped: {', '.join(skipped) or 'none'}. Capture more views with the whole "
                "board in this camera's image"
            )
    known = dict(known_intrinsics or {})
    extra = sorted(set(known) - set(cams))
    if extra:
        raise CaptureSetError(
            f"--intrinsics for camera(s) {extra} not calibrated here; cameras: {list(cams)}"
        )
    choices = {
        # all detected corners: the intrinsics step's inliers would be chosen under one model and favour it
        c: choose_distortion(dets.by_camera[c], cs.image_sizes[c])
        for c in cams
        if c not in known and (distortion == "auto" or compare_distortion)
    }
    intr = {
        c: calibrate_intrinsics(
            c,
            dets.by_camera[c],
            cs.image_sizes[c],
            min_views,
            known=(known[c].K, np.asarray(known[c].dist)) if c in known else None,
            model=choices[c].winner if distortion == "auto" and c in choices else _fixed_model(distortion),
        )
        for c in cams
    }
    # eye-to-hand cameras see the chain with the robot poses inverted (module docstring)
    robot = {v.id: v.base_T_tcp for v in cs.views}
    inverted = {i: inv(T) for i, T in robot.items()}
    seeds: dict[str, list[Seed]] = {}
    groups: dict[str, list[CameraProblem]] = {}
    guesses: dict[str, list[Mat4]] = {}
    for c in cams:
        r = intr[c]
        setup = cs.setup.get(c, "eye_in_hand")
        poses = inverted if setup == "eye_to_hand" else robot
        seeds[c] = opencv_seeds(r.K, r.dist, r.cam_T_target, poses, r.detections)
        try:
            best = best_seed(seeds[c])
        except ValueError:
            raise DegenerateDataError(
                f"camera {c!r}: every OpenCV hand-eye method failed; the robot poses need more rotation "
                "(tilts of 20-45 deg about different axes)"
            ) from None
        # best_seed picks a method that succeeded: both of its poses are set
        assert best.tool_T_cam is not None and best.base_T_target is not None
        k = known.get(c)
        groups.setdefault(setup, []).append(
            CameraProblem(
                c,
                cs.image_sizes[c],
                r.detections,
                k.cal9() if k else cal_vector(r.K[0, 0], r.K[1, 1], r.K[0, 2], r.K[1, 2], r.dist),
                best.tool_T_cam,
                r.sigma_px,
                k.mode if k else "free",
                k.prior_sigma9() if k and k.mode == "prior" else None,
            )
        )
        guesses.setdefault(setup, []).append(best.base_T_target)
    results = {
        setup: _refine(probs, inverted if setup == "eye_to_hand" else robot, mean_pose(guesses[setup]), setup)
        for setup, probs in groups.items()
    }
    res = _merge(list(results.values()))
    models = _models(res, cs.image_sizes, cs.setup)
    cov = {c: CameraCovariance(_drop_skew(res.covariance[c])) for c in cams}
    eih, eth = results.get("eye_in_hand"), results.get("eye_to_hand")
    calib = Calibration(
        cameras=models,
        covariances=cov,
        base_T_target=eih.base_T_target if eih else None,
        base_T_target_cov=eih.base_T_target_cov if eih else None,
        sigma_px=dict(res.sigma_px),
        rms_px={c: _rms(res, c) for c in cams},
        info={
            "capture": str(cs.root),
            "views": len(cs.views),
            "target": cs.target.to_dict(),
            "setup": {c: cs.setup.get(c, "eye_in_hand") for c in cams},
            "intrinsics": {c: known[c].describe() if c in known else "estimated" for c in cams},
            "distortion": {c: models[c].distortion_model for c in cams},
        },
        tool_T_target=eth.base_T_target if eth else None,
        tool_T_target_cov=eth.base_T_target_cov if eth else None,
    )
    return CalibrationRun(cs, dets, intr, seeds, res, calib, known, min_corners, choices)


def _fixed_model(distortion: str) -> str:
    return "plumb_bob" if distortion == "auto" else distortion


def _refine(problems: list[CameraProblem], poses: dict[str, Mat4], target0: Mat4, setup: str) -> RefineResult:
    # the rational terms leave a long flat valley that Levenberg-Marquardt crawls along (the real
    # ric_circle10x10 set: 677 iterations to converge, at the same RMS to 1e-4 px as after 143)
    rational = any(len(p.cal9) == 5 + len(DISTORTION_TERMS["rational"]) for p in problems)
    try:
        return refine(problems, poses, target0, max_iterations=RATIONAL_MAX_ITERATIONS if rational else 100)
    except DegenerateDataError as exc:
        # a static camera solved as a wrist one (or the reverse) fails this way: say which setup was used
        other = "eye_to_hand" if setup == "eye_in_hand" else "eye_in_hand"
        names = ", ".join(p.name for p in problems)
        raise DegenerateDataError(
            f"{exc} (camera(s) {names} solved as {setup}; if the set is {other}, say so with "
            f"`setup: {other}` in capture.yaml)"
        ) from None


def _merge(parts: list[RefineResult]) -> RefineResult:
    """One result over the groups (wrist and static cameras): per-camera entries joined, residuals
    concatenated; the target pose is the first group's (the calibration keeps each group's own)."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    return RefineResult(
        cal9={k: v for p in parts for k, v in p.cal9.items()},
        tool_T_cam={k: v for p in parts for k, v in p.tool_T_cam.items()},
        base_T_target=first.base_T_target,
        sigma_px={k: v for p in parts for k, v in p.sigma_px.items()},
        covariance={k: v for p in parts for k, v in p.covariance.items()},
        base_T_target_cov=first.base_T_target_cov,
        residuals=[r for p in parts for r in p.residuals],
        iterations=sum(p.iterations for p in parts),
        initial_cost=sum(p.initial_cost for p in parts),
        final_cost=sum(p.final_cost for p in parts),
        converged=all(p.converged for p in parts),
    )


def _rms(res: RefineResult, camera: str) -> float:
    r = np.concatenate([x.residual for x in res.residuals if x.camera == camera])
    return float(np.sqrt((r**2).sum(1).mean()))
