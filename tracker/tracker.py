"""The tracker: detections (or images) from the wrist cameras in, board + port poses with covariance out.

``Tracker(cameras, config).update(observation, world_T_tcp) -> TrackResult`` once per frame. The first
frame with enough detections solves the association (``association.py``) and a batch Levenberg-Marquardt
fit with re-association by projection and residual gating; it then seeds an ``ISAM2`` instance, and every
later frame associates its detections by projecting the current estimate, discovers components not seen
before, and adds its projection factors incrementally (the board is static, so every frame's factors stay:
the estimate is the fixed-interval smoothing of all frames). ``TrackResult.port(module, port)`` returns that
port's ``world_T_port`` and 6x6 covariance; a module not found raises :class:`UnknownTargetError` rather
than returning a neighbour.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cache
from typing import Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker import graph as G  # noqa: N812
from insertkit.tracker.association import (
    Instance,
    Lifted,
    ambiguous_rivals,
    assignment,
    board_hypothesis,
    cross_view_outliers,
    find_instances,
    lift,
    place_on_rail,
)
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.detection import Detection
from insertkit.tracker.errors import CalibrationMismatchError, UnknownTargetError
from insertkit.tracker.geometry import cal3ds2, project_world
from insertkit.tracker.keypoints import (
    KIND_RAILS,
    PORT_NAMES,
    board_T_component,
    catalog,
    module_name,
    parse_module,
    port_frames,
)
from insertkit.transforms import Mat4, inv


class Detector(Protocol):
    """Anything that turns wrist images into detections (the learned detector)."""

    def detect(
        self, images: Mapping[str, NDArray[np.uint8]], world_T_tcp: Mat4, prior: TrackResult | None
    ) -> dict[str, Detection]: ...


@dataclass(frozen=True)
class ComponentEstimate:
    module: str
    kind: str
    rail: int
    world_T_component: Mat4
    translation: float  # m along the rail
    yaw: float  # rad, on the rail
    cov6: NDArray[np.float64]  # of world_T_component, GTSAM [rot; trans] body-frame convention
    observations: int  # associated keypoints in this frame


@dataclass(frozen=True)
class TrackResult:
    """The tracker's state after one update."""

    ok: bool
    frame: int
    world_T_board: Mat4 | None
    board_cov6: NDArray[np.float64] | None
    components: dict[str, ComponentEstimate]
    cameras_used: tuple[str, ...]
    cameras_missing: tuple[str, ...]
    n_detections: int
    n_associated: int
    n_rejected: int
    rms_px: float
    latency_s: float
    timings_s: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    @property
    def degraded(self) -> bool:
        """True when a camera gave nothing this frame (the estimate rests on fewer views)."""
        return bool(self.cameras_missing)

    @property
    def modules(self) -> tuple[str, ...]:
        return tuple(sorted(self.components))

    def port(self, module: str, port: str) -> tuple[Mat4, NDArray[np.float64]]:
        """``(world_T_port, cov6)`` of the named port. cov6 is over [rotation (rad); translation (m)] of a
        right perturbation ``world_T_port @ Exp(delta)`` (the port frame), GTSAM's convention."""
        try:
            kind, _ = parse_module(module)
        except ValueError:
            raise UnknownTargetError(
                f"module {module!r} is not a board module; use nic_card_mount_0..4 or sc_port_0..1"
            ) from None
        if port not in PORT_NAMES[kind]:
            raise UnknownTargetError(f"port {port!r} is not on a {kind}; its ports: {list(PORT_NAMES[kind])}")
        if module not in self.components:
            raise UnknownTargetError(
                f"module {module!r} was not found on the board (found: {list(self.modules) or 'none'}); "
                "the tracker never substitutes a neighbour"
            )
        est = self.components[module]
        c_T_p = port_frames()[kind][port]
        world_T_port = est.world_T_component @ c_T_p
        A = gtsam.Pose3(inv(c_T_p)).AdjointMap()
        return world_T_port, A @ est.cov6 @ A.T

    def port_position_cov_world(self, module: str, port: str) -> NDArray[np.float64]:
        """3x3 covariance of the port origin in world axes (m^2)."""
        T, cov = self.port(module, port)
        R = T[:3, :3]
        return R @ cov[3:, 3:] @ R.T


@dataclass
class _Slot:
    kind: str
    rail: int


@dataclass
class _Assoc:
    camera: str
    det: int
    pose_key: int
    pt_key: int
    uv: NDArray[np.float64]
    sigma: float
    type_id: int
    model_index: int


class Tracker:
    """Multi-view, CAD-constrained, temporally aggregated tracking of the task board and its ports."""

    def __init__(
        self,
        cameras: Mapping[str, CameraModel],
        config: TrackerConfig | None = None,
        detector: Detector | None = None,
    ) -> None:
        if not cameras:
            raise CalibrationMismatchError("the tracker needs at least one calibrated camera")
        self.cameras = dict(cameras)
        self.config = config or TrackerConfig()
        self.detector = detector
        self.focus: tuple[str, str] | None = None
        self.factors = G.Factors(self.config, {n: cal3ds2(c) for n, c in self.cameras.items()})
        self.reset()

    # --- state ----------------------------------------------------------------------------------
    def reset(self) -> None:
        self.frame = 0
        self.slots: dict[int, _Slot] = {}
        self.points: set[int] = set()
        self.isam: gtsam.ISAM2 | None = None
        self.graph = gtsam.NonlinearFactorGraph()  # every factor iSAM2 holds (for a rebuild)
        self.values = gtsam.Values()
        self.last: TrackResult | None = None
        self.last_detections: dict[str, Detection] | None = None
        self._last_assocs: list[_Assoc] = []

    def set_focus(self, module: str, port: str) -> None:
        """The task's target: a learned detector refines it with full-resolution crops, and a first frame
        that cannot tell which card stands on its rail answers nothing (see ``association.py``)."""
        try:
            kind, _ = parse_module(module)
        except ValueError:
            raise UnknownTargetError(
                f"focus module {module!r} is not a board module; use nic_card_mount_0..4 or sc_port_0..1"
            ) from None
        if port not in PORT_NAMES[kind]:
            raise UnknownTargetError(
                f"focus port {port!r} is not on a {kind}; its ports: {list(PORT_NAMES[kind])}"
            )
        self.focus = (module, port)
        if self.detector is not None and hasattr(self.detector, "set_focus"):
            self.detector.set_focus(module, port)

    @property
    def initialized(self) -> bool:
        return self.isam is not None

    # --- input checks ---------------------------------------------------------------------------
    def _check_images(self, images: Mapping[str, NDArray]) -> None:
        for name, img in images.items():
            if name not in self.cameras:
                raise CalibrationMismatchError(
                    f"image from camera {name!r}, but the calibration has only {sorted(self.cameras)}; "
                    "pass a calibration that covers every camera you stream"
                )
            cam = self.cameras[name]
            h, w = np.asarray(img).shape[:2]
            if (w, h) != (cam.width, cam.height):
                raise CalibrationMismatchError(
                    f"camera {name!r}: image is {w}x{h} but the calibration is for {cam.width}x{cam.height}; "
                    "calibrate at this resolution or scale the calibration (CameraModel.scaled)"
                )

    def _check_detections(self, dets: Mapping[str, Detection]) -> None:
        for name, d in dets.items():
            if name not in self.cameras:
                raise CalibrationMismatchError(
                    f"detections for camera {name!r}, but the calibration has only {sorted(self.cameras)}"
                )
            if d.camera != name:
                raise CalibrationMismatchError(f"detections keyed {name!r} say they are from {d.camera!r}")
            cam = self.cameras[name]
            if len(d) and (
                np.any(d.uv < -0.5 - 1.0)
                or np.any(d.uv[:, 0] > cam.width - 0.5 + 1.0)
                or np.any(d.uv[:, 1] > cam.height - 0.5 + 1.0)
            ):
                raise CalibrationMismatchError(
                    f"camera {name!r}: detections fall outside the calibrated {cam.width}x{cam.height} image; "
                    "were they made at another resolution?"
                )

    # --- the update -----------------------------------------------------------------------------
    def update(
        self, observation: Mapping[str, Detection] | Mapping[str, NDArray], world_T_tcp: Mat4
    ) -> TrackResult:
        """One frame: detections per camera (or images, with a detector), and the TCP pose at capture."""
        t0 = time.perf_counter()
        world_T_tcp = np.asarray(world_T_tcp, float)
        if world_T_tcp.shape != (4, 4) or not np.all(np.isfinite(world_T_tcp)):
            raise CalibrationMismatchError("world_T_tcp must be a finite 4x4 pose")
        timings: dict[str, float] = {}
        obs = dict(observation)
        if obs and not all(isinstance(v, Detection) for v in obs.values()):
            if self.detector is None:
                raise TypeError("update() got images but the tracker has no detector; pass detections")
            self._check_images(obs)
            td = time.perf_counter()
            obs = self.detector.detect(obs, world_T_tcp, self.last)
            timings["detect"] = time.perf_counter() - td
        self._check_detections(obs)
        dets = {n: d for n, d in obs.items() if n in self.cameras}
        self.last_detections = dets
        wTc = {n: world_T_tcp @ c.tool_T_cam for n, c in self.cameras.items()}
        self.frame += 1
        tg = time.perf_counter()
        if not self.initialized:
            result = self._cold_start(dets, wTc, timings)
        else:
            result = self._incremental(dets, wTc, timings)
        timings["geometry"] = time.perf_counter() - tg
        result = _replace(result, latency_s=time.perf_counter() - t0, timings_s=timings)
        self.last = result
        return result

    # --- association by projection --------------------------------------------------------------
    def _prediction_table(self, values: gtsam.Values):
        """Every model point of the board and the present components: (type_id, model_index, pose_key,
        pt_key, world point), in catalogue order (board points first per type, then per slot)."""
        tables = _model_tables()
        parts = []
        wTb = G.world_T_board(values)
        bt = tables["board"]
        parts.append((bt[0], bt[1], np.full(len(bt[0]), G.B_KEY, np.uint64), bt[2], bt[3], wTb, bt[4]))
        for s, slot in self.slots.items():
            ct = tables[slot.kind]
            T = G.world_T_component(values, s)
            parts.append(
                (ct[0], ct[1], np.full(len(ct[0]), G.comp_key(s), np.uint64), ct[2], ct[3], T, ct[4])
            )
        # catalogue order (type by type; a component type's points slot by slot): the order the
        # associations, hence the factors, come in
        order = np.concatenate([p[6] for p in parts])
        world = np.concatenate([p[4] @ p[5][:3, :3].T + p[5][:3, 3] for p in parts])
        cat = [np.concatenate([p[i] for p in parts]) for i in range(4)]
        o = np.argsort(order, kind="stable")
        return cat[0][o], cat[1][o], cat[2][o], cat[3][o], world[o]

    def _associate(
        self, values: gtsam.Values, dets: Mapping[str, Detection], wTc: Mapping[str, Mat4]
    ) -> tuple[list[_Assoc], NDArray[np.float64]]:
        """Nearest prediction of the same type within the pixel gate; one detection per predicted point
        (the nearest; ties to the earlier detection). Also each association's distance to its prediction:
        its reprojection error (px) under ``values``."""
        c = self.config
        out: list[_Assoc] = []
        dists: list[NDArray[np.float64]] = []
        table = None
        for name, d in dets.items():
            if not len(d):
                continue
            if table is None:
                table = self._prediction_table(values)
                tid, mj, pk, ptk, world = table
                preds = list(zip(pk.tolist(), ptk.tolist(), tid.tolist(), mj.tolist(), strict=True))
                by_type = np.argsort(tid, kind="stable")  # predictions grouped by type, in table order
                sorted_tid = tid[by_type]
            # each detection against the predictions of its type only (at most one per rail or board point)
            dtid = d.type_ids
            lo, hi = np.searchsorted(sorted_tid, dtid, "left"), np.searchsorted(sorted_tid, dtid, "right")
            width = int((hi - lo).max())
            if not width:
                continue
            pos = lo[:, None] + np.arange(width)[None]  # (detections, candidates) in the sorted table
            cand = by_type[np.minimum(pos, len(tid) - 1)]
            puv = project_world(self.cameras[name], inv(wTc[name]), world)
            du = puv[cand] - d.uv[:, None, :]
            dist = np.sqrt(du[..., 0] * du[..., 0] + du[..., 1] * du[..., 1])
            dist[~np.isfinite(dist) | (pos >= hi[:, None])] = np.inf
            best = np.argmin(dist, axis=1)  # the first of equals: the earliest prediction in the table
            rmin = cand[np.arange(len(d)), best]
            dmin = dist[np.arange(len(d)), best]
            gate = np.maximum(c.pixel_gate_min, c.pixel_gate_sigma * d.sigma_px)
            ks = np.flatnonzero(dmin < gate)
            if not len(ks):
                continue
            rs, ds = rmin[ks], dmin[ks]
            order = np.lexsort((ks, ds, rs))  # per prediction: nearest, then earliest detection
            win = order[np.r_[True, rs[order][1:] != rs[order][:-1]]]
            _, first = np.unique(rs, return_index=True)  # a prediction's first claim fixes its order
            win = win[np.argsort(first, kind="stable")]
            sigma = d.sigma_px.tolist()
            for k, r in zip(ks[win].tolist(), rs[win].tolist(), strict=True):
                pose_key, pt_key, type_id, model_index = preds[r]
                out.append(_Assoc(name, k, pose_key, pt_key, d.uv[k], sigma[k], type_id, model_index))
            dists.append(ds[win])
        return out, np.concatenate(dists) if dists else np.zeros(0)

    # --- graph pieces ---------------------------------------------------------------------------
    def _structure_for_slot(self, slot: int, graph: gtsam.NonlinearFactorGraph) -> None:
        s = self.slots[slot]
        graph.add(self.factors.rail_prior(s.kind, s.rail))
        graph.add(self.factors.rail_constraint(s.kind, s.rail))

    def _add_points(self, assocs, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> None:
        for a in assocs:
            if a.pt_key not in self.points:
                self.points.add(a.pt_key)
                graph.add(self.factors.point_prior(a.type_id, a.model_index))
                values.insert(a.pt_key, catalog()[a.type_id].model[a.model_index])

    def _projection_graph(self, assocs, wTc, made: dict | None = None) -> gtsam.NonlinearFactorGraph:
        """The projection factors of ``assocs``; ``made`` (``_key`` -> factor) keeps the factors built
        for earlier rounds of the same frame, which re-associate mostly the same detections."""
        g = gtsam.NonlinearFactorGraph()
        poses: dict[str, gtsam.Pose3] = {}
        for a in assocs:
            key = _key(a)
            f = made.get(key) if made is not None else None
            if f is None:
                if a.camera not in poses:
                    poses[a.camera] = gtsam.Pose3(wTc[a.camera])
                f = self.factors.projection(a.camera, poses[a.camera], a.uv, a.sigma, a.pose_key, a.pt_key)
                if made is not None:
                    made[key] = f
            g.add(f)
        return g

    def _residuals(self, assocs, values: gtsam.Values, wTc) -> NDArray[np.float64]:
        """Reprojection error (px) of each association under ``values``."""
        out = np.full(len(assocs), np.inf)
        if not assocs:
            return out
        cat = catalog()
        model = np.array([cat[a.type_id].model[a.model_index] for a in assocs])
        pose_keys = np.array([a.pose_key for a in assocs], np.uint64)
        world = np.empty((len(assocs), 3))
        for key in np.unique(pose_keys):
            m = pose_keys == key
            T = values.atPose3(int(key)).inverse().matrix()  # world_T_object
            world[m] = model[m] @ T[:3, :3].T + T[:3, 3]
        cams = np.array([a.camera for a in assocs])
        uv = np.array([a.uv for a in assocs])
        for name in set(cams.tolist()):
            m = cams == name
            pred = project_world(self.cameras[name], inv(wTc[name]), world[m])
            out[m] = np.linalg.norm(pred - uv[m], axis=1)
        out[~np.isfinite(out)] = np.inf
        return out

    def _initial_slot_values(self, inst: Instance, wTb: Mat4, values: gtsam.Values) -> int:
        s = G.slot_of(inst.kind, inst.rail)
        lim = self.config.limits.for_rail(KIND_RAILS[inst.kind][inst.rail])
        t = float(np.clip(inst.t, lim.min_translation, lim.max_translation))
        values.insert(G.rail_key(s), np.array([t, inst.psi]))
        wTc = wTb @ board_T_component(inst.kind, inst.rail, t, inst.psi)
        values.insert(G.comp_key(s), gtsam.Pose3(inv(wTc)))
        return s

    # --- first frame ----------------------------------------------------------------------------
    def _cold_start(self, dets, wTc, timings) -> TrackResult:
        c = self.config
        ta = time.perf_counter()
        lifted = lift(dets, self.cameras, wTc, c.board_z, c.plane_gate)
        instances = find_instances(lifted, "nic_card", c) + find_instances(lifted, "sc_port", c)
        views = [(self.cameras[n], wTc[n]) for n in lifted.camera_names]
        hyp = board_hypothesis(lifted, instances, c, views)
        timings["associate"] = time.perf_counter() - ta
        n_det = sum(len(d) for d in dets.values())
        if hyp is None or (not hyp.instances and len(hyp.board_members) < 3):
            self.frame -= 1  # nothing was added; the next frame is a cold start again
            return self._failed(dets, "no board hypothesis explains the detections", n_det)
        focus = parse_module(self.focus[0]) if self.focus is not None else None
        rivals = ambiguous_rivals(hyp, c, focus)
        if rivals:
            self.frame -= 1
            rails = sorted(
                {f"{k}:{r}" for h in rivals for (k, r) in assignment(h)}
                - {f"{k}:{r}" for (k, r) in assignment(hyp)}
            )
            return self._failed(
                dets,
                f"ambiguous layout: a board pose one rail pitch away explains the detections as well "
                f"(it would use rails {rails}); no answer rather than a neighbour. A view of a board corner "
                "or of the end of the rail row resolves it",
                n_det,
            )
        wTb = hyp.world_T_board(c.board_z)
        values = gtsam.Values()
        values.insert(G.B_KEY, gtsam.Pose3(inv(wTb)))
        self.slots = {}
        for inst in hyp.instances:
            self.slots[G.slot_of(inst.kind, inst.rail)] = _Slot(inst.kind, inst.rail)
            self._initial_slot_values(inst, wTb, values)
        assocs = self._plane_associations(lifted, hyp)
        assocs = self._drop_cross_view(lifted, assocs, wTc)
        structure = gtsam.NonlinearFactorGraph()
        structure.add(self.factors.board_prior())
        for s in self.slots:
            self._structure_for_slot(s, structure)
        self.points = set()
        self._add_points(assocs, structure, values)
        ts = time.perf_counter()
        made: dict = {}  # projection factors by association, shared by the rounds below
        try:
            values = self._lm(
                structure, self._projection_graph(assocs, wTc, made), values, c.seed_fit_relative_tol
            )
            n_rej = 0
            for _ in range(c.reassociate_rounds):
                found, res = self._associate(values, dets, wTc)
                self._add_points(found, structure, values)
                keep = res <= c.outlier_sigma * np.array([a.sigma for a in found])
                n_rej = int((~keep).sum())
                kept = [a for a, k in zip(found, keep, strict=True) if k]
                unchanged = [_key(a) for a in kept] == [_key(a) for a in assocs]
                assocs = kept
                if unchanged:  # ``values`` already is the fit of these associations
                    break
                values = self._lm(structure, self._projection_graph(assocs, wTc, made), values)
            timings["solve"] = time.perf_counter() - ts
            graph = gtsam.NonlinearFactorGraph(structure)
            graph.push_back(self._projection_graph(assocs, wTc, made))
            self.graph = graph
            self.isam = self._new_isam()
            try:
                self.isam.update(graph, values)
            except RuntimeError:  # Cholesky met a nearly singular pivot (a weakly seen part): use QR
                self.isam = self._new_isam(qr=True)
                self.isam.update(graph, values)
        except RuntimeError as exc:  # GTSAM: an ill-posed first fit; try again on the next frame
            self.reset()
            return self._failed(dets, f"first fit failed ({str(exc).strip().splitlines()[0]})", n_det)
        self.values = self.isam.calculateEstimate()
        return self._result(dets, assocs, n_det, n_rej, wTc, timings)

    def _plane_associations(self, lifted: Lifted, hyp) -> list[_Assoc]:
        out = []
        for k, j in hyp.board_members.items():
            out.append(self._assoc_from_lifted(lifted, k, G.B_KEY, j))
        for inst in hyp.instances:
            s = G.slot_of(inst.kind, inst.rail)
            for k in inst.members:
                out.append(self._assoc_from_lifted(lifted, int(k), G.comp_key(s), 0))
        return out

    def _assoc_from_lifted(self, lifted: Lifted, k: int, pose_key: int, model_index: int) -> _Assoc:
        tid = int(lifted.type_id[k])
        return _Assoc(
            lifted.camera_names[lifted.cam[k]],
            int(lifted.det[k]),
            pose_key,
            G.point_key(tid, model_index),
            lifted.uv[k],
            float(lifted.sigma[k]),
            tid,
            model_index,
        )

    def _drop_cross_view(self, lifted: Lifted, assocs: list[_Assoc], wTc) -> list[_Assoc]:
        """Triangulate each keypoint seen in 3+ views; drop a view that disagrees (``association.py``)."""
        names = lifted.camera_names
        index = {(names[lifted.cam[k]], int(lifted.det[k])): k for k in range(len(lifted.cam))}
        groups: dict[tuple[int, int], list[int]] = {}
        for a in assocs:
            groups.setdefault((a.pose_key, a.pt_key), []).append(index[(a.camera, a.det)])
        cams = [self.cameras[n] for n in names]
        Ts = [wTc[n] for n in names]
        bad = cross_view_outliers(
            lifted, groups, cams, Ts, [inv(T) for T in Ts], self.config.pixel_gate_sigma
        )
        return [a for a in assocs if index[(a.camera, a.det)] not in bad]

    def _lm(
        self, structure, projections, values: gtsam.Values, relative_tol: float | None = None
    ) -> gtsam.Values:
        graph = gtsam.NonlinearFactorGraph(structure)
        graph.push_back(projections)
        return self._optimize(graph, values, relative_tol)

    def _optimize(
        self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, relative_tol: float | None = None
    ) -> gtsam.Values:
        """Levenberg-Marquardt with Cholesky, or QR where Cholesky finds the system nearly singular; it
        stops at ``relative_tol`` (default: the config's ``lm_relative_tol``)."""
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(self.config.lm_max_iterations)
        params.setRelativeErrorTol(self.config.lm_relative_tol if relative_tol is None else relative_tol)
        params.setAbsoluteErrorTol(1e-12)
        try:
            return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
        except RuntimeError:
            params.setLinearSolverType("MULTIFRONTAL_QR")
            return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()

    # --- later frames ---------------------------------------------------------------------------
    def _incremental(self, dets, wTc, timings) -> TrackResult:
        c = self.config
        ta = time.perf_counter()
        values = self.values
        assocs, res = self._associate(values, dets, wTc)
        new_graph = gtsam.NonlinearFactorGraph()
        new_values = gtsam.Values()
        new_assocs = self._discover(dets, wTc, assocs, values, new_graph, new_values)
        timings["associate"] = time.perf_counter() - ta
        ts = time.perf_counter()
        # residual gate on the predicted pixels (components found this frame passed the plane gate instead:
        # their first pose is only good to a millimetre or so)
        keep = res <= c.outlier_sigma * np.array([a.sigma for a in assocs]) if assocs else np.zeros(0, bool)
        n_rej = int((~keep).sum())
        assocs = [a for a, k in zip(assocs, keep, strict=True) if k] + new_assocs
        pts_values = gtsam.Values()
        self._add_points(assocs, new_graph, pts_values)
        new_values.insert(pts_values)
        new_graph.push_back(self._projection_graph(assocs, wTc))
        try:
            self.isam.update(new_graph, new_values)
            for _ in range(c.isam_extra_updates):
                self.isam.update()
        except RuntimeError:  # ill-conditioned increment: rebuild from every factor with a batch solve
            self.graph.push_back(new_graph)
            merged = gtsam.Values(values)
            merged.insert(new_values)
            self._rebuild(merged)
        else:
            self.graph.push_back(new_graph)
        self.values = self.isam.calculateEstimate()
        timings["solve"] = time.perf_counter() - ts
        n_det = sum(len(d) for d in dets.values())
        return self._result(dets, assocs, n_det, n_rej, wTc, timings)

    def _rebuild(self, values: gtsam.Values) -> None:
        """A fresh iSAM2 seeded by Levenberg-Marquardt over all factors so far."""
        values = self._optimize(self.graph, values)
        self.isam = self._new_isam(qr=True)
        self.isam.update(self.graph, values)

    def _new_isam(self, qr: bool = False) -> gtsam.ISAM2:
        """iSAM2 with Cholesky (fast) or QR factorization. The CAD constraints are 10 um tight while a
        part seen only in the coarse pass is weakly measured; that dynamic range can defeat Cholesky's
        pivot check, and QR (slower) then solves the same system."""
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.isam_relinearize_threshold)
        params.relinearizeSkip = 1
        if qr:
            params.setFactorization("QR")
        return gtsam.ISAM2(params)

    def _discover(self, dets, wTc, assocs, values, new_graph, new_values) -> list[_Assoc]:
        """Components not in the state yet: RANSAC over the detections nothing else explained."""
        c = self.config
        used = {(a.camera, a.det) for a in assocs}
        rest = {n: d.subset([k for k in range(len(d)) if (n, k) not in used]) for n, d in dets.items()}
        lifted = lift(rest, self.cameras, wTc, c.board_z, c.plane_gate)
        if len(lifted.cam) < c.min_instance_support:
            return []
        wTb = G.world_T_board(values)
        yaw = float(np.arctan2(wTb[1, 0], wTb[0, 0]))
        out: list[_Assoc] = []
        for kind in KIND_RAILS:
            for inst in find_instances(lifted, kind, c):
                rail, t, psi, ok = place_on_rail(inst, yaw, wTb[:2, 3], c)
                s = G.slot_of(kind, rail)
                # a component first seen later needs twice the support (a cluster of outliers is not one)
                strong = (
                    inst.support >= 2 * c.min_instance_support and len(set(lifted.type_id[inst.members])) > 3
                )
                if not ok or not strong or s in self.slots:
                    continue
                inst = Instance(kind, inst.phi, inst.c, inst.members, rail, t, psi)
                self.slots[s] = _Slot(kind, rail)
                self._initial_slot_values(inst, wTb, new_values)
                self._structure_for_slot(s, new_graph)
                for k in inst.members:
                    a = self._assoc_from_lifted(lifted, int(k), G.comp_key(s), 0)
                    # indices in ``rest`` -> indices in the original detections
                    orig = [i for i in range(len(dets[a.camera])) if (a.camera, i) not in used]
                    a.det = orig[a.det]
                    out.append(a)
        return out

    # --- results --------------------------------------------------------------------------------
    def _failed(self, dets, reason: str, n_det: int) -> TrackResult:
        used = tuple(n for n, d in dets.items() if len(d))
        missing = tuple(n for n in self.cameras if n not in used)
        return TrackResult(
            False, self.frame, None, None, {}, used, missing, n_det, 0, 0, float("nan"), 0.0, {}, (reason,)
        )

    def associations(self, module: str) -> list[tuple[str, int, NDArray[np.float64], NDArray[np.float64]]]:
        """This frame's keypoints the fit used for ``module``: (camera, detection index, pixel, CAD point
        in the component frame). For diagnostics and peer comparisons."""
        kind, rail = parse_module(module)
        key = G.comp_key(G.slot_of(kind, rail))
        cat = catalog()
        return [
            (a.camera, a.det, a.uv, cat[a.type_id].model[a.model_index])
            for a in self._last_assocs
            if a.pose_key == key
        ]

    def _result(self, dets, assocs, n_det, n_rej, wTc, timings) -> TrackResult:
        self._last_assocs = list(assocs)
        tc = time.perf_counter()
        values = self.values
        used = tuple(sorted({a.camera for a in assocs}))
        missing = tuple(n for n in self.cameras if n not in used)
        warnings = []
        if missing:
            warnings.append(
                f"no usable keypoints from camera(s) {', '.join(missing)}: the estimate rests on "
                f"{len(used)} of {len(self.cameras)} views this frame"
            )
        counts: dict[int, int] = {}
        for a in assocs:
            counts[a.pose_key] = counts.get(a.pose_key, 0) + 1
        comps: dict[str, ComponentEstimate] = {}
        for s, slot in sorted(self.slots.items()):
            key = G.comp_key(s)
            try:
                cov_v = self.isam.marginalCovariance(key)
            except RuntimeError:
                cov_v = np.full((6, 6), np.nan)
            r = values.atVector(G.rail_key(s))
            wT = G.world_T_component(values, s)
            est = ComponentEstimate(
                module_name(slot.kind, slot.rail),
                slot.kind,
                slot.rail,
                wT,
                float(r[0]),
                float(r[1]),
                G.inverse_cov(inv(wT), cov_v, np.eye(4)),
                counts.get(key, 0),
            )
            comps[est.module] = est
        try:
            cov_b = self.isam.marginalCovariance(G.B_KEY)
            wTb = G.world_T_board(values)
            board_cov = G.inverse_cov(inv(wTb), cov_b, np.eye(4))
        except RuntimeError:
            wTb, board_cov = G.world_T_board(values), None
        res = self._residuals(assocs, values, wTc) if assocs else np.zeros(0)
        timings["covariance"] = time.perf_counter() - tc
        return TrackResult(
            True,
            self.frame,
            wTb,
            board_cov,
            comps,
            used,
            missing,
            n_det,
            len(assocs),
            n_rej,
            float(np.sqrt(np.mean(res**2))) if len(res) else float("nan"),
            0.0,
            {},
            tuple(warnings),
        )


@cache
def _model_tables() -> dict[str, tuple]:
    """Per kind, the catalogue's model points as arrays: (type_id, model_index, pt_key, model point,
    catalogue position); the board's types carry all their model points, a component's one each."""
    out: dict[str, list] = {}
    for pos, t in enumerate(catalog()):
        rows = out.setdefault(t.kind, [])
        models = t.model if t.kind == "board" else t.model[:1]
        for j, m in enumerate(models):
            rows.append((t.index, j, G.point_key(t.index, j), np.asarray(m, float), pos))
    tables = {
        k: (
            np.array([r[0] for r in rows], np.int64),
            np.array([r[1] for r in rows], np.int64),
            np.array([r[2] for r in rows], np.uint64),
            np.array([r[3] for r in rows], float).reshape(-1, 3),
            np.array([r[4] for r in rows], np.int64),
        )
        for k, rows in out.items()
    }
    for arrays in tables.values():  # shared by every tracker: read-only
        for a in arrays:
            a.setflags(write=False)
    return tables


def _key(a: _Assoc) -> tuple[str, int, int, int]:
    """What identifies an association: which detection, on which model point of which part."""
    return (a.camera, a.det, a.pose_key, a.pt_key)


def _replace(r: TrackResult, **kw) -> TrackResult:
    from dataclasses import replace

    out = replace(r, **kw)
    return out


__all__ = ["ComponentEstimate", "Detector", "TrackResult", "Tracker"]
