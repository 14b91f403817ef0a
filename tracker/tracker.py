"""The tracker: detections (or images) from the wrist cameras in, board + port poses with covariance out.

``Tracker(cameras, config).update(observation, world_T_tcp) -> TrackResult`` once per frame. The first
frame with enough detections solves the association (``association/``) and a batch Levenberg-Marquardt
fit with re-association by projection and residual gating; it then seeds an ``ISAM2`` instance, and every
later frame associates its detections by projecting the current estimate, discovers components not seen
before, and adds its projection factors incrementally (the board is static, so every frame's factors stay:
the estimate is the fixed-interval smoothing of all frames). ``TrackResult.port(module, port)`` returns that
port's ``world_T_port`` and 6x6 covariance; a module not found raises :class:`UnknownTargetError` rather
than returning a neighbour.

The file is one idea, the tracker's state over frames (the first frame, the increments, the parts found
later); what it composes has a file each: ``result.py`` (the answer and its marginals),
``reassociation.py`` (association by projection), ``solver.py`` (LM, iSAM2, the QR fallback) and
``inputs.py`` (the checks against the calibration).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import replace
from typing import Any, Protocol

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.calib.camera import CameraModel
from insertkit.tracker import graph as G  # noqa: N812
from insertkit.tracker.association import (
    BoardHypothesis,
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
from insertkit.tracker.errors import CalibrationMismatchError
from insertkit.tracker.geometry import cal3ds2
from insertkit.tracker.inputs import check_detections, check_images
from insertkit.tracker.keypoints import (
    KIND_RAILS,
    board_T_component,
    catalog,
    parse_module,
)
from insertkit.tracker.reassociation import (
    Association,
    Slot,
    assoc_key,
    associate,
    from_lifted,
    residuals,
)
from insertkit.tracker.result import ComponentEstimate, TrackResult, estimates, target_kind
from insertkit.tracker.solver import lm, rebuilt_isam, seeded_isam
from insertkit.transforms import Mat4, inv


class Detector(Protocol):
    """Anything that turns wrist images into detections (the learned detector)."""

    def detect(
        self, images: Mapping[str, NDArray[np.uint8]], world_T_tcp: Mat4, prior: TrackResult | None
    ) -> dict[str, Detection]: ...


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
        self.slots: dict[int, Slot] = {}
        self.points: set[int] = set()
        self.isam: gtsam.ISAM2 | None = None
        self.graph = gtsam.NonlinearFactorGraph()  # every factor iSAM2 holds (for a rebuild)
        self.values = gtsam.Values()
        self.last: TrackResult | None = None
        self.last_detections: dict[str, Detection] | None = None
        self._last_assocs: list[Association] = []

    def set_focus(self, module: str, port: str) -> None:
        """The task's target: a learned detector refines it with full-resolution crops, and a first frame
        that cannot tell which card stands on its rail answers nothing (see ``association.py``)."""
        target_kind(module, port, "focus")
        self.focus = (module, port)
        if self.detector is not None and hasattr(self.detector, "set_focus"):
            self.detector.set_focus(module, port)

    @property
    def initialized(self) -> bool:
        return self.isam is not None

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
        obs: dict[str, Any] = dict(observation)
        if obs and not all(isinstance(v, Detection) for v in obs.values()):
            if self.detector is None:
                raise TypeError("update() got images but the tracker has no detector; pass detections")
            check_images(obs, self.cameras)
            td = time.perf_counter()
            obs = self.detector.detect(obs, world_T_tcp, self.last)
            timings["detect"] = time.perf_counter() - td
        check_detections(obs, self.cameras)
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
        result = replace(result, latency_s=time.perf_counter() - t0, timings_s=timings)
        self.last = result
        return result

    # --- graph pieces ---------------------------------------------------------------------------
    def _structure_for_slot(self, slot: int, graph: gtsam.NonlinearFactorGraph) -> None:
        s = self.slots[slot]
        graph.add(self.factors.rail_prior(s.kind, s.rail))
        graph.add(self.factors.rail_constraint(s.kind, s.rail))

    def _add_points(
        self, assocs: list[Association], graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> None:
        for a in assocs:
            if a.pt_key not in self.points:
                self.points.add(a.pt_key)
                graph.add(self.factors.point_prior(a.type_id, a.model_index))
                values.insert(a.pt_key, catalog()[a.type_id].model[a.model_index])

    def _projection_graph(
        self, assocs: list[Association], wTc: Mapping[str, Mat4], made: dict | None = None
    ) -> gtsam.NonlinearFactorGraph:
        """The projection factors of ``assocs``; ``made`` (``assoc_key`` -> factor) keeps the factors built
        for earlier rounds of the same frame, which re-associate mostly the same detections."""
        g = gtsam.NonlinearFactorGraph()
        poses: dict[str, gtsam.Pose3] = {}
        for a in assocs:
            key = assoc_key(a)
            f = made.get(key) if made is not None else None
            if f is None:
                if a.camera not in poses:
                    poses[a.camera] = gtsam.Pose3(wTc[a.camera])
                f = self.factors.projection(a.camera, poses[a.camera], a.uv, a.sigma, a.pose_key, a.pt_key)
                if made is not None:
                    made[key] = f
            g.add(f)
        return g

    def _initial_slot_values(self, inst: Instance, wTb: Mat4, values: gtsam.Values) -> int:
        assert inst.rail is not None  # a hypothesis' instances are on rails
        s = G.slot_of(inst.kind, inst.rail)
        lim = self.config.limits.for_rail(KIND_RAILS[inst.kind][inst.rail])
        t = float(np.clip(inst.t, lim.min_translation, lim.max_translation))
        values.insert(G.rail_key(s), np.array([t, inst.psi]))
        wTc = wTb @ board_T_component(inst.kind, inst.rail, t, inst.psi)
        values.insert(G.comp_key(s), gtsam.Pose3(inv(wTc)))
        return s

    # --- first frame ----------------------------------------------------------------------------
    def _cold_start(
        self, dets: Mapping[str, Detection], wTc: Mapping[str, Mat4], timings: dict[str, float]
    ) -> TrackResult:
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
            assert inst.rail is not None  # a hypothesis' instances are on rails
            self.slots[G.slot_of(inst.kind, inst.rail)] = Slot(inst.kind, inst.rail)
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
            values = lm(
                structure, self._projection_graph(assocs, wTc, made), values, c, c.seed_fit_relative_tol
            )
            n_rej = 0
            for _ in range(c.reassociate_rounds):
                found, res = associate(values, self.slots, dets, wTc, self.cameras, self.config)
                self._add_points(found, structure, values)
                keep = res <= c.outlier_sigma * np.array([a.sigma for a in found])
                n_rej = int((~keep).sum())
                kept = [a for a, k in zip(found, keep, strict=True) if k]
                unchanged = [assoc_key(a) for a in kept] == [assoc_key(a) for a in assocs]
                assocs = kept
                if unchanged:  # ``values`` already is the fit of these associations
                    break
                values = lm(structure, self._projection_graph(assocs, wTc, made), values, c)
            timings["solve"] = time.perf_counter() - ts
            graph = gtsam.NonlinearFactorGraph(structure)
            graph.push_back(self._projection_graph(assocs, wTc, made))
            self.graph = graph
            self.isam = seeded_isam(graph, values, c)
        except RuntimeError as exc:  # GTSAM: an ill-posed first fit; try again on the next frame
            self.reset()
            return self._failed(dets, f"first fit failed ({str(exc).strip().splitlines()[0]})", n_det)
        self.values = self.isam.calculateEstimate()
        return self._result(dets, assocs, n_det, n_rej, wTc, timings)

    def _plane_associations(self, lifted: Lifted, hyp: BoardHypothesis) -> list[Association]:
        out = []
        for k, j in hyp.board_members.items():
            out.append(from_lifted(lifted, k, G.B_KEY, j))
        for inst in hyp.instances:
            assert inst.rail is not None  # a hypothesis' instances are on rails
            s = G.slot_of(inst.kind, inst.rail)
            for k in inst.members:
                out.append(from_lifted(lifted, int(k), G.comp_key(s), 0))
        return out

    def _drop_cross_view(
        self, lifted: Lifted, assocs: list[Association], wTc: Mapping[str, Mat4]
    ) -> list[Association]:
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

    # --- later frames ---------------------------------------------------------------------------
    def _incremental(
        self, dets: Mapping[str, Detection], wTc: Mapping[str, Mat4], timings: dict[str, float]
    ) -> TrackResult:
        c = self.config
        ta = time.perf_counter()
        values = self.values
        assocs, res = associate(values, self.slots, dets, wTc, self.cameras, self.config)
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
        assert self.isam is not None  # initialized
        try:
            self.isam.update(new_graph, new_values)
            for _ in range(c.isam_extra_updates):
                self.isam.update()
        except RuntimeError:  # ill-conditioned increment: rebuild from every factor with a batch solve
            self.graph.push_back(new_graph)
            merged = gtsam.Values(values)
            merged.insert(new_values)
            self.isam = rebuilt_isam(self.graph, merged, c)
        else:
            self.graph.push_back(new_graph)
        self.values = self.isam.calculateEstimate()
        timings["solve"] = time.perf_counter() - ts
        n_det = sum(len(d) for d in dets.values())
        return self._result(dets, assocs, n_det, n_rej, wTc, timings)

    def _discover(
        self,
        dets: Mapping[str, Detection],
        wTc: Mapping[str, Mat4],
        assocs: list[Association],
        values: gtsam.Values,
        new_graph: gtsam.NonlinearFactorGraph,
        new_values: gtsam.Values,
    ) -> list[Association]:
        """Components not in the state yet: RANSAC over the detections nothing else explained."""
        c = self.config
        used = {(a.camera, a.det) for a in assocs}
        rest = {n: d.subset([k for k in range(len(d)) if (n, k) not in used]) for n, d in dets.items()}
        lifted = lift(rest, self.cameras, wTc, c.board_z, c.plane_gate)
        if len(lifted.cam) < c.min_instance_support:
            return []
        wTb = G.world_T_board(values)
        yaw = float(np.arctan2(wTb[1, 0], wTb[0, 0]))
        out: list[Association] = []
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
                self.slots[s] = Slot(kind, rail)
                self._initial_slot_values(inst, wTb, new_values)
                self._structure_for_slot(s, new_graph)
                for k in inst.members:
                    a = from_lifted(lifted, int(k), G.comp_key(s), 0)
                    # indices in ``rest`` -> indices in the original detections
                    orig = [i for i in range(len(dets[a.camera])) if (a.camera, i) not in used]
                    a.det = orig[a.det]
                    out.append(a)
        return out

    # --- results --------------------------------------------------------------------------------
    def _failed(self, dets: Mapping[str, Detection], reason: str, n_det: int) -> TrackResult:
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

    def _result(
        self,
        dets: Mapping[str, Detection],
        assocs: list[Association],
        n_det: int,
        n_rej: int,
        wTc: Mapping[str, Mat4],
        timings: dict[str, float],
    ) -> TrackResult:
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
        assert self.isam is not None  # both solves set it first
        comps, wTb, board_cov = estimates(self.isam, values, self.slots, counts)
        res = residuals(assocs, values, wTc, self.cameras) if assocs else np.zeros(0)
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


__all__ = ["ComponentEstimate", "Detector", "TrackResult", "Tracker"]
