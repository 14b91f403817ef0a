"""The simulated cell at run time: physics, the 500 Hz impedance loop, sensors, events and the record.

One `Workcell` is one trial. It implements both `insertkit.robot_io.RobotIO` (what a real cell gives a
deployable policy) and `Oracle` (the ground truth only privileged code is handed); the file stays one
because both are views of the same MuJoCo state and stepping, which a split would have to share.

A policy drives it with `move(world_T_tcp_target, gains, duration)` at its
own rate (10-20 Hz); the target is interpolated to the 500 Hz control loop, which runs two 1 ms physics
steps per cycle. Every step is checked for MuJoCo warnings: an unstable step raises `SimulationUnstableError`
and the episode is aborted with that reason, never scored.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numpy.typing import NDArray

from insertkit.board.config import HOME_JOINT_POSITIONS as HOME_Q
from insertkit.board.config import Trial
from insertkit.board.depths import ENTRANCE_DEPTH
from insertkit.board.grasp import configured_tcp_T_tip, noisy_tcp_T_tip
from insertkit.calib.camera import CameraModel
from insertkit.geometry_ctrl.impedance import CartesianImpedance, ImpedanceGains, TargetInterpolator
from insertkit.geometry_ctrl.kinematics import ArmKinematics, Payload
from insertkit.sim.assets import ur5e_mjcf_path
from insertkit.sim.hand import gripper_occluders
from insertkit.sim.world import (
    BASE_LINK_T_MENAGERIE_BASE,
    FLANGE_T_TCP,
    WORLD_T_ROBOT_BASE,
    WRIST3_T_FLANGE,
    PortInfo,
    WorldOptions,
    build_world,
)
from insertkit.transforms import Mat4, inv, make_T

CONTROL_DT = 0.002
TOUCH_HOLD_S = 1.0  # TouchPlugin time=1
TOUCH_GRACE_S = 0.010  # a contact gap shorter than this does not restart the hold (solver flicker)
OFFLIMIT_PERIOD_S = 0.2  # the off-limit plugin samples at 5 Hz
FT_NOISE = (0.2, 0.05)  # N, N m (Gazebo sensor sigma)
FT_PERIOD_CYCLES = 5  # the Gazebo F/T sensor runs at 100 Hz: one sample every 5 control cycles
_FT_SIGMA = np.repeat(FT_NOISE, 3)
TorqueLaw = Callable[[NDArray[np.float64], NDArray[np.float64]], NDArray[np.float64]]  # (q, dq) -> tau


class TaskTimeoutError(RuntimeError):
    """The task's time limit passed; the engine cancels the goal (no success is returned)."""


class SimulationUnstableError(RuntimeError):
    """MuJoCo raised a warning (bad acceleration, NaN, full contact buffer): the episode is void."""


@dataclass(frozen=True)
class InsertionEvent:
    module: str
    port: str
    time_s: float


@dataclass
class Trace:
    """The arrays the score is computed from: TCP state once per control cycle (500 Hz, as
    ControllerState), the tared F/T at the sensor's 100 Hz with its own timestamps."""

    t: list[float] = field(default_factory=list)
    tcp_pos: list[NDArray[np.float64]] = field(default_factory=list)
    tcp_vel: list[NDArray[np.float64]] = field(default_factory=list)
    t_force: list[float] = field(default_factory=list)
    force: list[NDArray[np.float64]] = field(default_factory=list)
    torque: list[NDArray[np.float64]] = field(default_factory=list)

    def arrays(self) -> dict[str, NDArray[np.float64]]:
        return {
            "t": np.asarray(self.t),
            "tcp_pos": np.asarray(self.tcp_pos).reshape(-1, 3),
            "tcp_vel": np.asarray(self.tcp_vel).reshape(-1, 3),
            "t_force": np.asarray(self.t_force),
            "force": np.asarray(self.force).reshape(-1, 3),
            "torque": np.asarray(self.torque).reshape(-1, 3),
        }


def _payload_in_last_link(
    model: mujoco.MjModel, data: mujoco.MjData, root_body: str, last_body: str
) -> Payload:
    """Composite inertia of a welded subtree, in the last link's frame (what pinocchio must carry)."""
    root_id = model.body(root_body).id
    last = data.body(last_body)
    R_last, p_last = last.xmat.reshape(3, 3), last.xpos
    ids = [i for i in range(model.nbody) if _is_descendant(model, i, root_id)]
    masses = model.body_mass[ids]
    m = float(masses.sum())
    coms = np.array([R_last.T @ (data.xipos[i] - p_last) for i in ids])
    com = (masses[:, None] * coms).sum(0) / m
    inertia = np.zeros((3, 3))
    for i, c, mi in zip(ids, coms, masses, strict=True):
        R_i = R_last.T @ data.ximat[i].reshape(3, 3)
        inertia += R_i @ np.diag(model.body_inertia[i]) @ R_i.T
        d = c - com
        inertia += mi * (d @ d * np.eye(3) - np.outer(d, d))
    return Payload(m, tuple(com), inertia)


def _is_descendant(model: mujoco.MjModel, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = model.body_parentid[body]
    return False


class Workcell:
    def __init__(
        self,
        trial: Trial,
        seed: int,
        options: WorldOptions | None = None,
        grasp_noise: bool = True,
        home_q: tuple[float, ...] | None = None,
        grasp_offset: Mat4 | None = None,
    ) -> None:
        self.trial = trial
        self.task = trial.task
        self.plug_type = self.task.plug_type
        self.rng = np.random.default_rng(seed)
        self.options = options or WorldOptions()
        self.time_limit: float | None = None  # s; the runner sets the task's limit
        cable = trial.cable
        tcp_T_tip = configured_tcp_T_tip(
            self.plug_type, cable.gripper_offset_xyz, (cable.roll, cable.pitch, cable.yaw)
        )
        self.tcp_T_tip_true = noisy_tcp_T_tip(tcp_T_tip, self.rng) if grasp_noise else tcp_T_tip
        if grasp_offset is not None:  # a plug held misoriented beyond the noise (a failure scenario)
            self.tcp_T_tip_true = self.tcp_T_tip_true @ grasp_offset
        self.tcp_T_tip_nominal = tcp_T_tip
        self.spec = build_world(trial, self.tcp_T_tip_true, self.options)
        self.model = mujoco.MjModel.from_xml_string(self.spec.xml)
        self.data = mujoco.MjData(self.model)
        self.home_q = np.asarray(home_q if home_q is not None else HOME_Q, dtype=float)
        self.data.qpos[:6] = self.home_q
        mujoco.mj_forward(self.model, self.data)
        payload = _payload_in_last_link(self.model, self.data, "ft_sensor", "wrist_3_link")
        self.kin = ArmKinematics(
            ur5e_mjcf_path(), BASE_LINK_T_MENAGERIE_BASE, WRIST3_T_FLANGE @ FLANGE_T_TCP, payload
        )
        self.controller = CartesianImpedance(self.kin, CONTROL_DT)
        # Another control law (the AIC bridge's controller modes): (q, dq) -> joint torques, run every
        # control cycle instead of the Cartesian impedance on `interp`; None keeps the built-in one.
        self.torque_law: TorqueLaw | None = None
        self._n_sub = round(CONTROL_DT / self.model.opt.timestep)
        self._index_geoms()
        self._renderer: dict[tuple[int, int], mujoco.Renderer] = {}
        self.reset()

    # --- set-up ---------------------------------------------------------------------------------
    def _index_geoms(self) -> None:
        m = self.model
        names = [m.geom(i).name for i in range(m.ngeom)]
        robot_root = m.body("base_link").id
        plug_body = m.body("plug").id
        board_root = m.body("task_board").id
        body_of = m.geom_bodyid
        self.is_robot = np.array(
            [_is_descendant(m, body_of[i], robot_root) and body_of[i] != plug_body for i in range(m.ngeom)]
        )
        self.is_offlimit = np.array(
            [
                _is_descendant(m, body_of[i], board_root) or names[i].startswith("enclosure/")
                for i in range(m.ngeom)
            ]
        )
        if self.plug_type == "sfp":
            plug_contact = [m.geom("plug/tip_contact").id]
        else:  # the SC touch target is any sc_plug collision
            plug_contact = [i for i in range(m.ngeom) if body_of[i] == plug_body]
        self.is_plug_contact = np.zeros(m.ngeom, bool)
        self.is_plug_contact[plug_contact] = True
        self.plate_port = np.full(m.ngeom, -1)
        self.port_keys: list[tuple[str, str]] = []
        for key, info in self.spec.ports.items():
            if info.plug_type == self.plug_type:
                self.plate_port[m.geom(info.contact_geom).id] = len(self.port_keys)
                self.port_keys.append(key)
        self.geom_names = names
        self.plug_body = plug_body
        self.tcp_site = m.site("tcp").id
        self.ft_force_adr = m.sensor_adr[m.sensor("ft_force").id]
        self.ft_torque_adr = m.sensor_adr[m.sensor("ft_torque").id]
        self.ft_site = m.site("ft_site").id

    def reset(self, settle_s: float = 0.3) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:6] = self.home_q
        mujoco.mj_forward(self.model, self.data)
        self.time_offset = 0.0
        self.controller.reset()
        base_T_tcp = self.kin.fk(self.home_q)
        self.interp = TargetInterpolator(base_T_tcp, base_T_tcp)
        self.gains = ImpedanceGains.uniform(600.0, 40.0, 70.0, 4.0)
        self.trace = Trace()
        self.touch_start: float | None = None
        self.touch_last: float | None = None
        self.touch_port: int | None = None
        self.event: InsertionEvent | None = None
        self.offlimit_contacts: list[tuple[float, str, str]] = []
        self.stage_times: dict[str, float] = {}
        self._next_offlimit_check = 0.0
        self._ft_tare_world = np.zeros(6)
        self.recording = False
        self.run(settle_s)
        self.tare()
        self.t0 = self.data.time
        self.trace = Trace()
        self.recording = True
        self.world_T_tip_start = self.world_T_tip()

    def place_arm(self, q: NDArray[np.float64]) -> None:
        """Put the arm at joints `q`, at rest, and recompute the frames, with no physics step: a teleport
        for scenes and capture poses, where no dynamics may run in between."""
        self.data.qpos[:6] = q
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    # --- frames ---------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time - getattr(self, "t0", 0.0))

    @property
    def done(self) -> bool:
        """The cell ended the trial: the insertion event fired (the engine stops a task there)."""
        return self.event is not None

    def calibration(self, scale: float = 1.0) -> dict[str, CameraModel]:
        """The wrist cameras' models at `scale` of the full 1152 x 1024: the rig the views are rendered
        with, which is the calibration a perfect `insertkit calibrate` would give."""
        return {n: c.scaled(scale / self.options.camera_scale) for n, c in self.spec.cameras.items()}

    def gripper_occluders(self) -> list:
        """The hand's CAD as convex parts in the TCP frame (`sim.hand`)."""
        return gripper_occluders(self.model, self.data, self.world_T_tcp())

    def world_T_tcp(self) -> Mat4:
        return make_T(self.data.site_xmat[self.tcp_site].reshape(3, 3), self.data.site_xpos[self.tcp_site])

    def world_T_tip(self) -> Mat4:
        """Ground truth plug tip (privileged: for teachers, rewards and scoring, never observations)."""
        b = self.data.body(self.plug_body)
        return make_T(b.xmat.reshape(3, 3), b.xpos)

    def port(self, module: str | None = None, port: str | None = None) -> PortInfo:
        key = (module or self.task.target_module_name, port or self.task.port_name)
        if key not in self.spec.ports:
            raise KeyError(f"port {key} is not on this board; present: {sorted(self.spec.ports)}")
        return self.spec.ports[key]

    def tcp_twist_world(self) -> NDArray[np.float64]:
        v = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, self.tcp_site, v, 0)
        return np.concatenate([v[3:], v[:3]])  # [linear; angular], world axes

    # --- sensors --------------------------------------------------------------------------------
    def ft_raw(self) -> NDArray[np.float64]:
        """Raw wrench in the sensor frame: what the tool side applies to the sensor, with noise."""
        d = self.data.sensordata
        w = self.rng.standard_normal(6) * _FT_SIGMA  # same draws as normal(0, sigma) per axis
        w[:3] -= d[self.ft_force_adr : self.ft_force_adr + 3]
        w[3:] -= d[self.ft_torque_adr : self.ft_torque_adr + 3]
        return w

    def _sensor_R_world(self) -> NDArray[np.float64]:
        return self.data.site_xmat[self.ft_site].reshape(3, 3).T

    def tare(self, samples: int = 50) -> None:
        """Store the current wrench world-fixed, as aic_controller does, and subtract it from now on."""
        R = self._sensor_R_world().T
        acc = np.zeros(6)
        for _ in range(samples):
            w = self.ft_raw()
            acc += np.concatenate([R @ w[:3], R @ w[3:]])
        self._ft_tare_world = acc / samples

    def ft_tared(self) -> NDArray[np.float64]:
        R = self._sensor_R_world()
        w = self.ft_raw()  # a fresh array: subtract the rotated tare in place
        w[:3] -= R @ self._ft_tare_world[:3]
        w[3:] -= R @ self._ft_tare_world[3:]
        return w

    # --- stepping -------------------------------------------------------------------------------
    def move(self, world_T_target: Mat4, gains: ImpedanceGains | None = None, duration: float = 0.05) -> None:
        """Command a TCP pose target reached by interpolation over `duration`, and run that long."""
        if gains is not None:
            self.gains = gains
        steps = max(1, round(duration / CONTROL_DT))
        base_T_target = inv(WORLD_T_ROBOT_BASE) @ world_T_target
        self.interp.retarget(self.interp.current, base_T_target, steps)
        self.run(steps * CONTROL_DT)

    def run(self, duration: float) -> None:
        if self.recording and self.time_limit is not None and self.time >= self.time_limit:
            raise TaskTimeoutError(f"time limit {self.time_limit:.0f} s reached")
        for _ in range(max(1, round(duration / CONTROL_DT))):
            self._control_cycle()
            if self.event is not None:
                return

    def _control_cycle(self) -> None:
        m, d = self.model, self.data
        q, dq = d.qpos[:6].copy(), d.qvel[:6].copy()
        if self.torque_law is not None:
            tau = self.torque_law(q, dq)
        else:
            tau = self.controller.torque(q, dq, self.interp.next(), self.gains)
        d.ctrl[:6] = tau
        for _ in range(self._n_sub):
            mujoco.mj_step(m, d)
        if np.count_nonzero(d.warning.number):  # any warning voids the episode
            bad = [mujoco.mjtWarning(i).name for i in np.flatnonzero(d.warning.number)]
            raise SimulationUnstableError(f"MuJoCo warning {bad} at t={d.time:.3f} s")
        if not self.recording:
            return
        t = self.time
        self._check_touch(t)
        if t >= self._next_offlimit_check:
            self._check_offlimit(t)
            self._next_offlimit_check += OFFLIMIT_PERIOD_S
        tr = self.trace
        tr.t.append(t)
        tr.tcp_pos.append(d.site_xpos[self.tcp_site].copy())
        tr.tcp_vel.append(self.tcp_twist_world()[:3])
        if len(tr.t) % FT_PERIOD_CYCLES == 0:
            w = self.ft_tared()
            tr.t_force.append(t)
            tr.force.append(w[:3])
            tr.torque.append(w[3:])

    def _contact_pairs(self) -> NDArray[np.int64]:
        n = self.data.ncon
        if n == 0:
            return np.zeros((0, 2), int)
        return np.asarray(self.data.contact.geom[:n]).reshape(n, 2)

    def _check_touch(self, t: float) -> None:
        touching = None
        if self.data.ncon:  # plain Python ints and lists: numpy element access costs ~1 us per pair
            plug, plate = self.is_plug_contact.tolist(), self.plate_port.tolist()
            for a, b in self._contact_pairs().tolist():
                if plug[a] and plate[b] >= 0:
                    touching = plate[b]
                elif plug[b] and plate[a] >= 0:
                    touching = plate[a]
        if touching is None:
            if self.touch_last is not None and t - self.touch_last > TOUCH_GRACE_S:
                self.touch_start = self.touch_last = self.touch_port = None
            return
        if self.touch_port != touching or self.touch_start is None:
            self.touch_start, self.touch_port = t, touching
        self.touch_last = t
        if t - self.touch_start >= TOUCH_HOLD_S and self.event is None:
            module, port = self.port_keys[touching]
            self.event = InsertionEvent(module, port, t)

    def _check_offlimit(self, t: float) -> None:
        for a, b in self._contact_pairs():
            if (self.is_robot[a] and self.is_offlimit[b]) or (self.is_robot[b] and self.is_offlimit[a]):
                self.offlimit_contacts.append((t, self.geom_names[a], self.geom_names[b]))

    # --- rendering ------------------------------------------------------------------------------
    def render(
        self,
        camera: str,
        width: int | None = None,
        height: int | None = None,
        depth: bool = False,
        data: mujoco.MjData | None = None,
    ) -> NDArray:
        """One view of the live state, or of `data` (another MjData of this model: a stored state, e.g. the
        AIC bridge's 20 Hz observation rendered when the policy asks for it)."""
        cam = self.spec.cameras.get(camera)
        if width is None or height is None:
            width, height = (cam.width, cam.height) if cam else self.options.overview_size
        key = (height, width)
        if key not in self._renderer:
            self._renderer[key] = mujoco.Renderer(self.model, height, width)
        r = self._renderer[key]
        opt = mujoco.MjvOption()
        if cam is not None:  # wrist views: board, plug, gripper; not the arm
            opt.geomgroup[:] = [1, 1, 0, 0, 0, 0]
        if depth:
            r.enable_depth_rendering()
        else:
            r.disable_depth_rendering()
        r.update_scene(self.data if data is None else data, camera=camera, scene_option=opt)
        return r.render().copy()

    def close(self) -> None:
        for r in self._renderer.values():
            r.close()
        self._renderer.clear()

    def mark_stage(self, name: str) -> None:
        """A policy names the stage it enters; the record keeps each stage's start (sim seconds)."""
        self.stage_times[name] = self.time

    def board_top_z(self) -> float:
        """World z of the highest point of the task board and its parts. The randomization moves the board
        in x, y and yaw only and every layout holds a NIC card, so this is the cell's fixed geometry (the
        same to 2e-16 m on every trial), which a real cell gives from its configuration."""
        m, d = self.model, self.data
        board = m.body("task_board").id
        top = -np.inf
        for g in range(m.ngeom):
            if _is_descendant(m, m.geom_bodyid[g], board) and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
                R = d.geom_xmat[g].reshape(3, 3)
                top = max(top, d.geom_xpos[g][2] + np.abs(R[2]) @ m.geom_size[g])
        return float(top)

    # --- ground-truth summaries -----------------------------------------------------------------
    def tip_in_port(self, module: str | None = None, port: str | None = None) -> Mat4:
        return inv(self.port(module, port).world_T_port) @ self.world_T_tip()

    def entrance_depth(self) -> float:
        return ENTRANCE_DEPTH[self.plug_type]
