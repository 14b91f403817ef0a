"""The CAD-constrained factor graph (GTSAM) of the board, its components and their keypoints.

Variables (one set per board; frames follow ``board/cad.py``):

* ``b0``: ``board_T_world`` (``gtsam.Pose3``), the inverse of the board pose;
* ``c<s>``: ``comp_T_world`` of the component in slot ``s`` (NIC rail i: s = i; SC rail j: s = 5 + j);
* ``r<s>``: its rail offset ``[t, yaw]`` (a 2-vector: translation along the rail in m, yaw in rad);
* ``p<n>``: the CAD keypoints in their component frame, held by tight priors (constants).

Poses are stored inverted (object-to-world as ``object_T_world``) so that every keypoint can use GTSAM's
C++ ``GenericProjectionFactorCal3DS2`` with ``body_P_sensor = world_T_cam``: the factor's camera pose is
``object_T_world * world_T_cam = object_T_cam`` and it projects the CAD point in the object frame. Python
callbacks are needed only for the few structural factors:

* the board prior (``CustomFactor``): x, y, yaw soft (the randomization range), z, roll, pitch tight;
* one rail constraint per component (``CustomFactor``): ``board_T_world == board_T_comp(rail, r) *
  comp_T_world`` within ``cad_sigma`` (the CAD tolerance);
* the rail-offset prior (``PriorFactorVector``): the translation and yaw limits as soft priors.

Projection factors carry a robust loss (Huber by default) over the detector's pixel sigma. Covariances
come from ``gtsam.Marginals`` (batch) or ``ISAM2.marginalCovariance`` in GTSAM's convention: 6x6 over
[rotation; translation] of a right (body-frame) perturbation.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numpy.typing import NDArray

from insertkit.board.config import NIC_RAILS
from insertkit.tracker.config import TrackerConfig
from insertkit.tracker.keypoints import KIND_RAILS, board_T_component, catalog
from insertkit.transforms import Mat4

B_KEY = gtsam.symbol("b", 0)
TAU = 2 * math.pi
N_NIC = len(NIC_RAILS)


def slot_of(kind: str, rail: int) -> int:
    return rail if kind == "nic_card" else N_NIC + rail


def kind_rail_of(slot: int) -> tuple[str, int]:
    return ("nic_card", slot) if slot < N_NIC else ("sc_port", slot - N_NIC)


def comp_key(slot: int) -> int:
    return gtsam.symbol("c", slot)


def rail_key(slot: int) -> int:
    return gtsam.symbol("r", slot)


def point_key(type_id: int, model_index: int) -> int:
    return gtsam.symbol("p", type_id * 8 + model_index)


def rpy_of(R: NDArray[np.float64]) -> tuple[float, float, float]:
    """ROS roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll). (Scalar ``math``: it runs at every
    linearization and error evaluation of the board prior.)"""
    pitch = math.asin(min(1.0, max(-1.0, -float(R[2, 0]))))
    return math.atan2(float(R[2, 1]), float(R[2, 2])), pitch, math.atan2(float(R[1, 0]), float(R[0, 0]))


class Factors:
    """Builds the graph's factors for one camera rig and one set of priors."""

    def __init__(self, config: TrackerConfig, calibrations: dict[str, gtsam.Cal3DS2]) -> None:
        self.config = config
        self.cal = calibrations
        self._noise: dict[float, gtsam.noiseModel.Base] = {}

    # --- priors and structure -------------------------------------------------------------------
    def board_prior(self) -> gtsam.CustomFactor:
        c = self.config
        x0, y0 = np.mean(c.board_x_range), np.mean(c.board_y_range)
        yaw0 = float(np.mean(c.board_yaw_range))
        sig = [
            (c.board_x_range[1] - c.board_x_range[0]) / 2,
            (c.board_y_range[1] - c.board_y_range[0]) / 2,
            c.board_z_sigma,
            c.board_tilt_sigma,
            c.board_tilt_sigma,
            (c.board_yaw_range[1] - c.board_yaw_range[0]) / 2,
        ]

        def fn(
            this: gtsam.CustomFactor, values: gtsam.Values, H: list[NDArray[np.float64]] | None
        ) -> NDArray[np.float64]:
            M = values.atPose3(B_KEY).inverse().matrix()  # world_T_board
            roll, pitch, yaw = rpy_of(M[:3, :3])
            if H is not None:
                # Vb Exp(xi), xi = [w; v], moves world_T_board to Exp(-xi) world_T_board: its translation by
                # [t]x w - v and its rotation by -w about world axes, i.e. the ZYX angles by -E^-1 w (E maps
                # angle rates to the world angular velocity)
                cy, sy = math.cos(yaw), math.sin(yaw)
                cp, tp = math.cos(pitch), math.tan(pitch)
                E_inv = np.array([[cy / cp, sy / cp, 0.0], [-sy, cy, 0.0], [cy * tp, sy * tp, 1.0]])
                x, y, z = M[:3, 3]
                J = np.zeros((6, 6))
                J[:3, :3] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
                J[:3, 3:] = -np.eye(3)
                J[3:, :3] = -E_inv
                H[0] = J
            return np.array(
                [
                    M[0, 3] - x0,
                    M[1, 3] - y0,
                    M[2, 3] - c.board_z,
                    roll,
                    pitch,
                    (yaw - yaw0 + math.pi) % TAU - math.pi,
                ]
            )

        return gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(np.array(sig)), [B_KEY], fn)

    def rail_prior(self, kind: str, rail: int) -> gtsam.PriorFactorVector:
        c = self.config
        lim = c.limits.for_rail(KIND_RAILS[kind][rail])
        mid = (lim.min_translation + lim.max_translation) / 2
        half = (lim.max_translation - lim.min_translation) / 2
        yaw_sigma = c.nic_yaw_limit if kind == "nic_card" else c.sc_yaw_sigma
        return gtsam.PriorFactorVector(
            rail_key(slot_of(kind, rail)),
            np.array([mid, 0.0]),
            gtsam.noiseModel.Diagonal.Sigmas(np.array([half, yaw_sigma])),
        )

    def rail_constraint(self, kind: str, rail: int) -> gtsam.CustomFactor:
        """``Log(inv(Vc) * inv(F(r)) * Vb)`` with analytic Jacobians (``F = board_T_comp``)."""
        s = slot_of(kind, rail)
        keys = [B_KEY, rail_key(s), comp_key(s)]

        def fn(
            this: gtsam.CustomFactor, values: gtsam.Values, H: list[NDArray[np.float64]] | None
        ) -> NDArray[np.float64]:
            Vb, r, Vc = values.atPose3(keys[0]), values.atVector(keys[1]), values.atPose3(keys[2])
            Fm = board_T_component(kind, rail, float(r[0]), float(r[1]))
            F = gtsam.Pose3(Fm)
            Y = F.inverse().compose(Vb)
            X = Vc.inverse().compose(Y)
            J = np.zeros((6, 6), order="F")
            e = gtsam.Pose3.Logmap(X, J)
            if H is not None:
                R = Fm[:3, :3]
                D = np.zeros((6, 2))
                D[3:, 0] = R.T[:, 0]  # d/dt: along board x, in F's body frame
                D[:3, 1] = R.T[:, 2]  # d/dyaw: about board z
                H[0] = J
                H[1] = -J @ Y.inverse().AdjointMap() @ D
                H[2] = -J @ X.inverse().AdjointMap()
            return e

        return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(6, self.config.cad_sigma), keys, fn)

    def point_prior(self, type_id: int, model_index: int) -> gtsam.PriorFactorPoint3:
        p = catalog()[type_id].model[model_index]
        return gtsam.PriorFactorPoint3(
            point_key(type_id, model_index), p, gtsam.noiseModel.Isotropic.Sigma(3, 1e-7)
        )

    # --- measurements ---------------------------------------------------------------------------
    def _pixel_noise(self, sigma: float) -> gtsam.noiseModel.Base:
        key = round(float(sigma), 4)
        if key not in self._noise:
            base = gtsam.noiseModel.Isotropic.Sigma(2, key)
            c = self.config
            est = {
                "huber": lambda: gtsam.noiseModel.mEstimator.Huber.Create(c.robust_k),
                "cauchy": lambda: gtsam.noiseModel.mEstimator.Cauchy.Create(c.robust_k),
                "tukey": lambda: gtsam.noiseModel.mEstimator.Tukey.Create(max(c.robust_k, 4.685)),
            }
            if c.robust == "none":
                self._noise[key] = base
            elif c.robust in est:
                self._noise[key] = gtsam.noiseModel.Robust.Create(est[c.robust](), base)
            else:
                raise ValueError(f"robust loss {c.robust!r} is not known; use huber, cauchy, tukey or none")
        return self._noise[key]

    def projection(
        self,
        camera: str,
        world_T_cam: gtsam.Pose3,
        uv: NDArray[np.float64],
        sigma: float,
        pose_key: int,
        pt_key: int,
    ) -> gtsam.GenericProjectionFactorCal3DS2:
        return gtsam.GenericProjectionFactorCal3DS2(
            np.asarray(uv, float),
            self._pixel_noise(sigma),
            pose_key,
            pt_key,
            self.cal[camera],
            False,
            False,
            world_T_cam,
        )


def world_T_component(values: gtsam.Values, slot: int) -> Mat4:
    return values.atPose3(comp_key(slot)).inverse().matrix()


def world_T_board(values: gtsam.Values) -> Mat4:
    return values.atPose3(B_KEY).inverse().matrix()


def inverse_cov(comp_T_world: Mat4, cov_V: NDArray[np.float64], comp_T_x: Mat4) -> NDArray[np.float64]:
    """Covariance of ``world_T_x = inv(comp_T_world) @ comp_T_x`` from that of ``comp_T_world``.

    With ``V' = V Exp(xi)``: ``inv(V') C = P Exp(-Ad(P^-1) xi)`` where ``P = inv(V) C``; both in GTSAM's
    [rotation; translation] body-frame convention.
    """
    P = gtsam.Pose3(np.linalg.inv(comp_T_world) @ comp_T_x)
    A = P.inverse().AdjointMap()
    return A @ cov_V @ A.T


__all__ = [
    "B_KEY",
    "Factors",
    "comp_key",
    "inverse_cov",
    "kind_rail_of",
    "point_key",
    "rail_key",
    "slot_of",
    "world_T_board",
    "world_T_component",
]
