"""A team of Minilab robots in one MuJoCo world: the physical plant of the unicycle teams.

:class:`MuJoCoPlant` is a :class:`~dmpc.plants.base.Plant`: the loop hands it
every robot's command ``(v, omega)`` held over the control sample (10 Hz on
the Minilab) and it steps one MuJoCo world holding the whole team at the
physics rate (1 kHz by default) in between.  Each robot (the model of
:mod:`dmpc.plants.minilab`) has two driven wheels and a caster; the command
goes through the differential-drive map to two wheel speed set-points, and a
PI velocity servo per wheel with torque saturation (the robot's Roboteq
controller in closed-loop speed mode) computes the wheel torques at every
physics step.  The plant returns poses as odometry would (encoder
dead-reckoning at the physics rate, optionally with quantised encoders and
measurement noise), or the simulator's ground truth (``feedback="truth"``).

Besides the poses it records, per control step, what only physics has:
wheel torques (peak and the share of physics steps at the limit),
longitudinal and lateral slip, the wheel speeds, the ground-truth poses and
the contacts between robots read from MuJoCo's contact list (not from
distances).  :meth:`MuJoCoPlant.record` returns them as arrays and
:meth:`MuJoCoPlant.attach` copies them into a result's ``extras`` (and a summary
into its ``meta``), so that ``result.save`` writes them with the run.

:class:`ChainedPosePlant` runs the chained-form fixed-time agents
(:mod:`dmpc.fixedtime.agents`, state ``(theta, omega, q2, q3)``, input
``(u1, u2)``) on any team plant of poses: it converts their states to poses
and their inputs to held ``(v, omega)`` commands with
:mod:`dmpc.fixedtime.chained`, and the new poses back.

MuJoCo is imported when a :class:`MuJoCoPlant` is built (``pip install 'dmpc[physics]'``);
importing this module needs only numpy.

Example
-------
>>> import numpy as np
>>> from dmpc.plants.mujoco import MuJoCoPlant
>>> plant = MuJoCoPlant(1)
>>> x = plant.step(0.0, 0.1, [np.zeros(3)], [np.array([0.2, 0.0])])   # (v, omega) held for 0.1 s
>>> x[0].shape, plant.record()["wheel_torque_peak"].shape
((3,), (1, 1, 2))
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import DimensionError, NonFiniteError, ParameterError, ParameterTypeError
from ..fixedtime.chained import chained_to_pose, pose_to_chained
from ..validation import choice, numbers, positive_float, positive_int
from .base import step_length, team_step_arrays
from .minilab import MinilabParams, minilab_mjcf, wheel_speeds

__all__ = ["FEEDBACK", "ChainedPosePlant", "MuJoCoPlant", "quat_yaw"]

#: What a :class:`MuJoCoPlant` returns as the robots' poses.
FEEDBACK = ("odometry", "truth")
#: Physics steps between two odometry updates (10 ms at 1 kHz; the heading is unwrapped there too).
ODOMETRY_EVERY = 10
#: Where :class:`ChainedPosePlant` takes the chained state's ``omega`` from.
OMEGA_SOURCES = ("command", "measured")


#: Most robots in one world, and most physics steps per call (or per settling at a reset).
MAX_ROBOTS = 10_000
MAX_SUBSTEPS = 10**5  # 100 s at the default 1 ms step: a longer call is not a control period
#: Largest start position (m) and heading (rad) a robot is placed at.
MAX_POSITION = 1e6
MAX_HEADING = 1e6
#: Interpenetration (m) of two robots' bodies at their start poses above which the start is refused.
OVERLAP_TOLERANCE = 1e-4


def _time(t: object) -> float:
    """Return ``t`` as a finite time in seconds, or raise a named error."""
    if isinstance(t, (bool, np.bool_)) or not isinstance(t, (int, float, np.integer, np.floating)):
        raise ParameterTypeError(f"t must be a time in seconds (a number), got {t!r}")
    value = float(t) if abs(t) < 1e300 else math.inf
    if not math.isfinite(value):
        raise ParameterError(f"t must be a finite time, got {t!r}")
    return value


def quat_yaw(quat: np.ndarray) -> np.ndarray:
    """Yaw (rad, in ``(-pi, pi]``) of unit quaternions ``(w, x, y, z)``, shape (..., 4) -> (...)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2 * np.pi) - np.pi


def _mujoco() -> Any:
    try:
        import mujoco
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("MuJoCoPlant needs MuJoCo: pip install 'dmpc[physics]'") from exc
    return mujoco


class MuJoCoPlant:
    """One MuJoCo world of ``n_robots`` Minilabs, stepped at the physics rate between control samples.

    Parameters
    ----------
    n_robots : int
        Robots in the world (the team's ``N``; agent ``i`` drives robot ``i``).
    params : MinilabParams, optional
        The robot model (defaults: the thesis's Minilab with the stated assumptions).
    timestep : float
        Physics step, s (default 1e-3: 1 kHz).
    control_period : float, optional
        The loop's sampling period, s, checked here against ``timestep`` (every
        :meth:`step` checks its own ``dt`` as well).
    feedback : {"odometry", "truth"}
        Return the encoder dead-reckoning (default) or MuJoCo's ground truth.
    encoder_cpr : int, optional
        Encoder counts per wheel revolution (quantisation of the odometry); ideal when ``None``.
    pose_noise : float or (3,) array_like
        Standard deviation of white noise added to the returned poses, m, m, rad (default 0).
    seed : int, optional
        Seed of the noise (re-seeded at every :meth:`reset`).
    settle : float
        Seconds simulated at rest after a reset (wheels held), so that the
        robots sit on their contacts before the first command (default 0.2).

    Raises
    ------
    ParameterError
        ``n_robots < 1``, a non-positive ``timestep``, a ``control_period``
        shorter than ``timestep`` (a command rate above the physics rate) or
        not a multiple of it, an unknown ``feedback``, a non-positive
        ``encoder_cpr``, negative ``pose_noise`` or ``settle``; the robot's
        parameters are checked by :class:`MinilabParams` (non-positive mass or
        radius...).
    ImportError
        MuJoCo is not installed.

    Notes
    -----
    The plant owns the robots' physical state.  The states handed to
    :meth:`step` place the robots when a run starts (the first call, or a call
    whose ``t`` does not continue the plant's clock, as at ``t = 0`` of a new
    run: :meth:`reset`); afterwards they are ignored and the world moves on.
    Poses are unwrapped (the heading is continuous).
    """

    def __init__(
        self,
        n_robots: int,
        params: MinilabParams | None = None,
        *,
        timestep: float = 1e-3,
        control_period: float | None = None,
        feedback: str = "odometry",
        encoder_cpr: int | None = None,
        pose_noise: object = 0.0,
        seed: int | None = None,
        settle: float = 0.2,
    ) -> None:
        n_robots = positive_int("n_robots", n_robots, maximum=MAX_ROBOTS)
        self.params = MinilabParams() if params is None else params
        if not isinstance(self.params, MinilabParams):
            raise ParameterError(f"params must be a MinilabParams, got {type(self.params).__name__}")
        self.N = int(n_robots)
        self.timestep = positive_float("timestep", timestep)
        self.control_period = None
        if control_period is not None:
            self.control_period = positive_float("control_period", control_period)
            self.substeps(self.control_period, "control_period")
        self.feedback = choice("feedback", feedback, FEEDBACK)
        if encoder_cpr is not None and (isinstance(encoder_cpr, bool) or not isinstance(encoder_cpr, (int, np.integer))
                                        or encoder_cpr < 1):  # fmt: skip
            raise ParameterError(f"encoder_cpr must be a positive integer or None, got {encoder_cpr!r}")
        self.encoder_cpr = None if encoder_cpr is None else int(encoder_cpr)
        noise = numbers("pose_noise", pose_noise, "() or (3,)")
        if noise.shape not in ((), (3,)):
            raise DimensionError(f"pose_noise must be a scalar or (3,) (m, m, rad), got shape {noise.shape}")
        noise = np.broadcast_to(noise, (3,)).copy()
        if not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ParameterError(f"pose_noise must be non-negative (m, m, rad), got {pose_noise!r}")
        self.pose_noise = noise
        self.seed = None if seed is None else positive_int("seed", seed, minimum=0)
        self.settle = positive_float("settle", settle, strict=False)
        if self.settle / self.timestep > MAX_SUBSTEPS:
            raise ParameterError(f"settle = {self.settle:g} s would be {self.settle / self.timestep:.3g} physics steps "
                                 f"(at most {MAX_SUBSTEPS:g})")  # fmt: skip
        mj = _mujoco()
        self._mj = mj
        start = np.column_stack([np.zeros(self.N), 2.0 * np.arange(self.N), np.zeros(self.N)])
        self.xml = minilab_mjcf(start, self.params, timestep=self.timestep)
        self.model = mj.MjModel.from_xml_string(self.xml)
        self.data = mj.MjData(self.model)
        m = self.model
        name = mj.mj_name2id
        root = [m.jnt_qposadr[name(m, mj.mjtObj.mjOBJ_JOINT, f"robot{i}_root")] for i in range(self.N)]
        vroot = [m.jnt_dofadr[name(m, mj.mjtObj.mjOBJ_JOINT, f"robot{i}_root")] for i in range(self.N)]
        wheels = [[name(m, mj.mjtObj.mjOBJ_JOINT, f"robot{i}_{s}") for s in ("left", "right")] for i in range(self.N)]
        self._qpos_root = np.array(root)
        self._qvel_root = np.array(vroot)
        self._qpos_wheel = np.array([[m.jnt_qposadr[j] for j in row] for row in wheels])
        self._qvel_wheel = np.array([[m.jnt_dofadr[j] for j in row] for row in wheels])
        # Index arrays of the hot loop: root position (N, 2), quaternion (N, 4), linear velocity (N, 2), yaw rate (N,).
        self._i_pos = self._qpos_root[:, None] + np.arange(2)
        self._i_quat = self._qpos_root[:, None] + 3 + np.arange(4)
        self._i_lin = self._qvel_root[:, None] + np.arange(2)
        self._i_rate = self._qvel_root + 5  # the free joint's angular velocity is in the body frame
        hub = [[m.sensor_adr[name(m, mj.mjtObj.mjOBJ_SENSOR, f"robot{i}_{s}_hub")] for s in ("left", "right")]
               for i in range(self.N)]  # fmt: skip
        #: sensordata of the wheel-centre velocimeters: forward (N, 2) and lateral (N, 2) speeds in the chassis frame.
        self._i_hub_fwd = np.array(hub)
        self._i_hub_lat = self._i_hub_fwd + 1
        self._act = np.array([[name(m, mj.mjtObj.mjOBJ_ACTUATOR, f"robot{i}_{s}") for s in ("left", "right")]
                              for i in range(self.N)])  # fmt: skip
        owner = {f"robot{i}{part}": i for i in range(self.N) for part in ("", "_left_wheel", "_right_wheel")}
        body_robot = np.array([owner.get(mj.mj_id2name(m, mj.mjtObj.mjOBJ_BODY, b) or "", -1) for b in range(m.nbody)])
        #: Robot of every geom (-1: the floor).
        self.geom_robot = body_robot[m.geom_bodyid]
        self._t: float | None = None
        self._records: dict[str, list[np.ndarray]] = {}

    # ------------------------------------------------------------------ clock and reset
    def substeps(self, dt: float, name: str = "dt") -> int:
        """Return the physics steps in a control step of ``dt`` seconds.

        Raises
        ------
        ParameterError
            ``dt`` shorter than the physics ``timestep`` (a command rate above the
            physics rate) or not an integer multiple of it (named ``name``).
        """
        dt = positive_float(name, dt)
        if dt < self.timestep * (1 - 1e-9):
            raise ParameterError(f"{name} = {dt:g} s is shorter than the physics timestep {self.timestep:g} s: "
                                 "the command rate must not exceed the physics rate")  # fmt: skip
        if dt / self.timestep > MAX_SUBSTEPS:
            raise ParameterError(f"{name} = {dt:g} s would be {dt / self.timestep:.3g} physics steps of "
                                 f"{self.timestep:g} s (at most {MAX_SUBSTEPS:g} per call)")  # fmt: skip
        n = round(dt / self.timestep)
        if abs(n * self.timestep - dt) > 1e-9 * max(dt, 1.0):
            raise ParameterError(f"{name} = {dt:g} s is not an integer multiple of the physics timestep "
                                 f"{self.timestep:g} s")  # fmt: skip
        return int(n)

    def reset(self, poses: object, t: float = 0.0) -> None:
        """Place the robots at ``poses`` (N, 3) at rest, let them settle, and start the clock at ``t``.

        Clears the record, the servo integrators and the odometry (which starts at ``poses``).
        """
        arr = self._rows("poses", poses, 3)
        if arr.shape != (self.N, 3):
            raise DimensionError(f"poses must have shape ({self.N}, 3), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ParameterError("poses must be finite to place the robots")
        far = np.flatnonzero((np.abs(arr[:, :2]) > MAX_POSITION).any(axis=1) | (np.abs(arr[:, 2]) > MAX_HEADING))
        if far.size:
            i = int(far[0])
            raise ParameterError(f"robot {i} cannot be placed at {arr[i].tolist()}: positions must be within "
                                 f"{MAX_POSITION:g} m and headings within {MAX_HEADING:g} rad (beyond, MuJoCo's "
                                 "contacts and the heading's unwrapping lose their precision)")  # fmt: skip
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        self._place(arr, z=self.params.wheel_radius)
        self._refuse_overlaps(arr)
        self._integral = np.zeros((self.N, 2))
        settle_steps = round(self.settle / self.timestep)
        for _ in range(settle_steps):  # held at zero wheel speed while the contacts settle
            self._servo(np.zeros((self.N, 2)))
            mj.mj_step(m, d)
        if settle_steps:
            z = d.qpos[self._qpos_root + 2].copy()
            self._place(arr, z=z, keep_tilt=True)
        self._integral = np.zeros((self.N, 2))
        self._yaw = arr[:, 2].copy()
        self._odo = arr.copy()
        self._enc = self._encoders()
        self._rng = np.random.default_rng(self.seed)
        self._records = {"true_pose": [arr.copy()]}
        self._t = float(t)

    def _refuse_overlaps(self, poses: np.ndarray) -> None:
        """Refuse start poses at which two robots' bodies interpenetrate (MuJoCo's contact list, at placement)."""
        d = self.data
        for c in d.contact[: d.ncon]:
            ra, rb = int(self.geom_robot[c.geom[0]]), int(self.geom_robot[c.geom[1]])
            if ra >= 0 and rb >= 0 and ra != rb and c.dist < -OVERLAP_TOLERANCE:
                i, j = sorted((ra, rb))
                raise ParameterError(f"robots {i} and {j} overlap at their start poses {poses[i].tolist()} and "
                                     f"{poses[j].tolist()} (bodies interpenetrating by {-c.dist:.3g} m)")  # fmt: skip

    def _check_stable(self, before: np.ndarray) -> None:
        """Raise when MuJoCo met a NaN, infinite or huge value during the last steps (it then resets the world)."""
        mj, d = self._mj, self.data
        kinds = (mj.mjtWarning.mjWARN_BADQPOS, mj.mjtWarning.mjWARN_BADQVEL, mj.mjtWarning.mjWARN_BADQACC)
        for kind, count in zip(kinds, before):
            if d.warning[int(kind)].number > count:
                dof = int(d.warning[int(kind)].lastinfo)
                body = int(self.model.dof_bodyid[dof]) if 0 <= dof < self.model.nv else -1
                names = {f"robot{i}{part}": i for i in range(self.N) for part in ("", "_left_wheel", "_right_wheel")}
                robot = names.get(self._mj.mj_id2name(self.model, mj.mjtObj.mjOBJ_BODY, body) or "", None)
                start = "" if self._t is None else f" in the step from t = {self._t:g} s"
                raise NonFiniteError(f"the physics diverged{start}: MuJoCo met a NaN, infinite or huge value "
                                     f"({kind.name} at DOF {dof}, robot {robot}) and reset the world, so no robot's "
                                     "pose is known after it", agent=robot)  # fmt: skip

    def _warnings(self) -> np.ndarray:
        """MuJoCo's counts of bad positions, velocities and accelerations so far."""
        mj, d = self._mj, self.data
        return np.array([d.warning[int(k)].number for k in (mj.mjtWarning.mjWARN_BADQPOS,
                                                              mj.mjtWarning.mjWARN_BADQVEL,
                                                              mj.mjtWarning.mjWARN_BADQACC)])  # fmt: skip

    def _place(self, poses: np.ndarray, z: object, keep_tilt: bool = False) -> None:
        """Write the root poses (position, yaw; roll and pitch kept when ``keep_tilt``), zero every velocity."""
        d = self.data
        zz = np.broadcast_to(np.asarray(z, dtype=float), (self.N,))
        for i, (adr, pose) in enumerate(zip(self._qpos_root, poses)):
            tilt = np.array([1.0, 0.0, 0.0, 0.0])
            if keep_tilt:  # remove the yaw from the settled orientation, keep its roll and pitch
                q = d.qpos[adr + 3 : adr + 7].copy()
                half = -0.5 * float(quat_yaw(q))
                tilt = _quat_mul(np.array([math.cos(half), 0, 0, math.sin(half)]), q)
            half = 0.5 * pose[2]
            d.qpos[adr : adr + 3] = (pose[0], pose[1], zz[i])
            d.qpos[adr + 3 : adr + 7] = _quat_mul(np.array([math.cos(half), 0, 0, math.sin(half)]), tilt)
        d.qvel[:] = 0.0
        d.qacc_warmstart[:] = 0.0
        self._mj.mj_forward(self.model, d)

    # ------------------------------------------------------------------ physics
    def _encoders(self) -> np.ndarray:
        """Wheel angles (N, 2) as the encoders report them (quantised with ``encoder_cpr``), rad."""
        phi = self.data.qpos[self._qpos_wheel]
        if self.encoder_cpr is None:
            return phi.copy()
        count = 2 * np.pi / self.encoder_cpr
        return np.floor(phi / count) * count

    def _servo(self, w_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """PI wheel-speed servo with torque saturation and anti-windup; writes ``ctrl``, returns (torque, saturated)."""
        p = self.params
        tau_max = p.wheel_torque_limit
        err = w_ref - self.data.qvel[self._qvel_wheel]
        integral = self._integral + self.timestep * err
        raw = p.servo_kp * err + p.servo_ki * integral
        tau = np.minimum(np.maximum(raw, -tau_max), tau_max)
        saturated = tau != raw
        # Conditional integration: the integrator stops while saturated in the direction of the error.
        hold = saturated & (err * raw > 0)
        if hold.any():
            integral[hold] = self._integral[hold]
        self._integral = integral
        self.data.ctrl[self._act] = tau
        return tau, saturated

    def true_poses(self) -> np.ndarray:
        """Ground-truth poses (N, 3) of the axle midpoints: x, y (m) and the unwrapped yaw (rad)."""
        q = self.data.qpos
        yaw = quat_yaw(q[self._i_quat])
        return np.column_stack([q[self._i_pos], self._yaw + _wrap(yaw - self._yaw)])

    def body_velocities(self) -> np.ndarray:
        """Forward speed, lateral speed (m/s, body frame, at the axle midpoint) and yaw rate (rad/s), (N, 3)."""
        fwd, lat, rate, _ = self._body_velocities()
        return np.column_stack([fwd, lat, rate])

    def _body_velocities(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Forward and lateral speed, yaw rate and yaw (wrapped), each (N,)."""
        v = self.data.qvel
        lin = v[self._i_lin]
        yaw = quat_yaw(self.data.qpos[self._i_quat])
        c, s = np.cos(yaw), np.sin(yaw)
        return c * lin[:, 0] + s * lin[:, 1], c * lin[:, 1] - s * lin[:, 0], v[self._i_rate], yaw

    def yaw_rates(self) -> np.ndarray:
        """Yaw rates (N,) of the robots now (what a gyro reads), rad/s."""
        return self.data.qvel[self._i_rate].copy()

    def wheel_velocities(self) -> np.ndarray:
        """Wheel speeds (N, 2) relative to the chassis, ``(left, right)``, rad/s."""
        return self.data.qvel[self._qvel_wheel].copy()

    def drive(self, wheel_speeds: object, duration: float) -> np.ndarray:
        """Hold wheel-speed set-points (N, 2) (rad/s, left and right) for ``duration`` seconds; return the true poses.

        The low-level entry (open-loop checks); :meth:`step` drives through it.
        Needs a :meth:`reset` first.  The wheel speed limit is not applied here.
        """
        if self._t is None:
            raise ParameterError("drive() needs reset(poses) first")
        w = np.broadcast_to(np.asarray(wheel_speeds, dtype=float), (self.N, 2)).copy()
        if not np.all(np.isfinite(w)):
            raise ParameterError("wheel_speeds must be finite")
        self._advance(w, self.substeps(float(duration), "duration"))
        self._t += float(duration)
        return self.true_poses()

    def _advance(self, w_ref: np.ndarray, n: int) -> None:
        """``n`` physics steps with the set-points ``w_ref`` held; one record row."""
        mj, m, d, p = self._mj, self.model, self.data, self.params
        before = self._warnings()
        r = p.wheel_radius
        peak = np.zeros((self.N, 2))
        sat = np.zeros((self.N, 2))
        slip = np.zeros((self.N, 2))
        lateral = np.zeros((self.N, 2))
        contacts = np.zeros((self.N, self.N))
        qvel, sensors = d.qvel, d.sensordata
        wheel, fwd, lat = self._qvel_wheel, self._i_hub_fwd, self._i_hub_lat
        for j in range(n):
            rim = r * qvel[wheel]
            tau, saturated = self._servo(w_ref)
            mj.mj_step(m, d)  # its sensors read the state before the step, the state ``rim`` was read from
            np.maximum(peak, np.abs(tau), out=peak)
            sat += saturated
            # rim speed minus the forward speed of the wheel centre; the sideways speed of the wheel centres
            np.maximum(slip, np.abs(rim - sensors[fwd]), out=slip)
            np.maximum(lateral, np.abs(sensors[lat]), out=lateral)
            if d.ncon:
                g = d.contact.geom[: d.ncon]
                ra, rb = self.geom_robot[g[:, 0]], self.geom_robot[g[:, 1]]
                hit = (ra >= 0) & (rb >= 0) & (ra != rb)
                if hit.any():
                    touch = np.zeros((self.N, self.N), dtype=bool)
                    touch[ra[hit], rb[hit]] = True
                    contacts += touch | touch.T
            if (j + 1) % ODOMETRY_EVERY == 0 or j == n - 1:
                self._odometry()
        self._check_stable(before)
        true = self.true_poses()
        rec = self._records
        for key, value in (("true_pose", true), ("wheel_torque_peak", peak), ("wheel_torque_saturated", sat / n),
                           ("wheel_slip", slip), ("lateral_slip", lateral.max(axis=1)), ("robot_contacts", contacts),
                           ("wheel_speed", d.qvel[self._qvel_wheel].copy()), ("wheel_speed_command", w_ref.copy()),
                           ("odometry_pose", self._odo.copy())):  # fmt: skip
            rec.setdefault(key, []).append(value)

    def _odometry(self) -> None:
        """Dead-reckon from the encoder counts since the last update (an arc per update); follow the true yaw."""
        p = self.params
        r, b = p.wheel_radius, p.track_width
        enc = self._encoders()
        dphi = enc - self._enc
        self._enc = enc
        ds = (0.5 * r) * (dphi[:, 0] + dphi[:, 1])
        dth = (r / b) * (dphi[:, 1] - dphi[:, 0])
        odo = self._odo
        mid = odo[:, 2] + 0.5 * dth
        odo[:, 0] += ds * np.cos(mid)
        odo[:, 1] += ds * np.sin(mid)
        odo[:, 2] += dth
        yaw = quat_yaw(self.data.qpos[self._i_quat])
        self._yaw = self._yaw + _wrap(yaw - self._yaw)  # unwrapped: the yaw turns far less than pi per update

    # ------------------------------------------------------------------ the Plant contract
    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Advance the world over ``[t, t + dt)`` with the commands ``u`` held; return the poses at ``t + dt``.

        Parameters
        ----------
        t : float
            Start of the step, s (a ``t`` that does not continue the plant's clock resets the world to ``x``).
        dt : float
            Control step, s (an integer multiple of the physics ``timestep``).
        x : sequence of N numpy.ndarray, shape (3,)
            Poses ``(x, y, theta)`` at ``t`` (used to place the robots at a reset).
        u : sequence of N numpy.ndarray, shape (2,)
            Commands ``(v, omega)`` (m/s, rad/s), mapped to wheel speeds
            (:func:`~dmpc.plants.minilab.wheel_speeds`) clipped to the wheel speed limit.

        Returns
        -------
        list of N numpy.ndarray, shape (3,)
            Odometry (or true) poses at ``t + dt``, with the measurement noise.

        Raises
        ------
        DimensionError
            Not N poses (3,) and N commands (2,).
        ParameterError
            ``dt`` shorter than the physics timestep or not a multiple of it.
        """
        X, U = self._rows("x", x, 3), self._rows("u", u, 2)
        if X.shape != (self.N, 3) or U.shape != (self.N, 2):
            raise DimensionError(f"this world holds {self.N} robots: x must be {self.N} poses (3,) and u {self.N} "
                                 f"commands (v, omega), got shapes {X.shape} and {U.shape}")  # fmt: skip
        n = self.substeps(dt)
        t = _time(t)
        if self._t is None or abs(t - self._t) > 1e-9 * max(1.0, abs(t)):
            self.reset(X, t)
        U = np.where(np.isfinite(U), U, 0.0)  # a robot never receives a non-finite command
        limit = self.params.wheel_speed_limit
        w_ref = np.clip(wheel_speeds(U[:, 0], U[:, 1], self.params), -limit, limit)
        self._advance(w_ref, n)
        self._t = float(t) + float(dt)
        poses = self._odo.copy() if self.feedback == "odometry" else self.true_poses()
        if np.any(self.pose_noise > 0):
            poses = poses + self._rng.normal(0.0, 1.0, poses.shape) * self.pose_noise
        return [row.copy() for row in poses]

    def _rows(self, name: str, value: object, size: int) -> np.ndarray:
        """``value`` (one vector per robot) as an (N, size) float array, or a named error."""
        if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.ndim == 2:
            return value
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)) \
                or (isinstance(value, np.ndarray) and value.ndim == 0):  # fmt: skip
            raise ParameterTypeError(f"{name} must be {self.N} vectors ({size},), one per robot, got {value!r}")
        rows = [numbers(f"{name}[{i}]", v, f"({size},)").reshape(-1) for i, v in enumerate(value)]
        if not rows:
            return np.zeros((0, size))
        if len({r.size for r in rows}) > 1:
            raise DimensionError(f"{name} must be {self.N} vectors ({size},), got sizes {[r.size for r in rows]}")
        return np.array(rows, dtype=float).reshape(len(rows), -1)

    def describe(self) -> dict[str, Any]:
        """JSON-able description: ``plant = "mujoco"``, the physics settings and every model parameter."""
        return {
            "type": "MuJoCoPlant",
            "plant": "mujoco",
            "mujoco_version": getattr(self._mj, "__version__", "unknown"),
            "n_robots": self.N,
            "timestep": self.timestep,
            "physics_rate_hz": 1.0 / self.timestep,
            "control_period": self.control_period,
            "feedback": self.feedback,
            "encoder_cpr": self.encoder_cpr,
            "pose_noise": self.pose_noise.tolist(),
            "seed": self.seed,
            "settle": self.settle,
            "servo": "PI on each wheel speed, torque clipped to the wheel torque limit, conditional integration",
            "model": self.params.describe(),
        }

    # ------------------------------------------------------------------ the record
    def record(self) -> dict[str, np.ndarray]:
        """Return the physics record of the run since the last reset.

        Returns
        -------
        dict of str to numpy.ndarray
            For ``S`` control steps of ``N`` robots:

            - ``true_pose`` (S+1, N, 3): ground-truth poses at the samples, m, m, rad;
            - ``odometry_pose`` (S, N, 3): the dead-reckoning at the end of each step;
            - ``wheel_torque_peak`` (S, N, 2): largest ``|torque|`` per wheel (left, right), N m;
            - ``wheel_torque_saturated`` (S, N, 2): share of the physics steps at the torque limit;
            - ``wheel_slip`` (S, N, 2): largest ``|r w - v_wheel|`` (rim speed minus the
              wheel centre's forward speed), m/s;
            - ``lateral_slip`` (S, N): largest sideways speed of the wheel centres, m/s;
            - ``robot_contacts`` (S, N, N): physics steps in which robots ``i`` and
              ``j`` touched (MuJoCo's contact list; symmetric);
            - ``wheel_speed``, ``wheel_speed_command`` (S, N, 2): wheel speeds at the end
              of the step and the set-points, rad/s.
        """
        out = {}
        for key, rows in self._records.items():
            out[key] = np.array(rows) if rows else np.zeros((0, self.N))
        return out

    def summary(self) -> dict[str, Any]:
        """Scalar measures of the record: peak and saturated torque, slip, contacts (JSON-able)."""
        rec = self.record()
        if "wheel_torque_peak" not in rec:
            return {}
        contacts = rec["robot_contacts"]
        pairs = [[i, j] for i in range(self.N) for j in range(i + 1, self.N) if contacts[:, i, j].sum() > 0]
        return {
            "peak_wheel_torque_Nm": float(rec["wheel_torque_peak"].max()),
            "wheel_torque_limit_Nm": self.params.wheel_torque_limit,
            "saturated_share": float(rec["wheel_torque_saturated"].mean()),
            "peak_wheel_slip_m_s": float(rec["wheel_slip"].max()),
            "peak_lateral_slip_m_s": float(rec["lateral_slip"].max()),
            "contact_steps": int(np.triu(contacts.sum(axis=0), 1).sum()),
            "contact_pairs": pairs,
            "odometry_drift_m": float(np.max(np.linalg.norm(rec["odometry_pose"][:, :, :2]
                                                            - rec["true_pose"][1:, :, :2], axis=2))),
        }  # fmt: skip

    def attach(self, result: Any) -> Any:
        """Copy :meth:`record` into ``result.extras`` and :meth:`summary` into ``result.meta["physics"]``.

        Raises
        ------
        DimensionError
            The record does not match the result (another run's plant).
        """
        if not all(hasattr(result, a) for a in ("steps", "N", "extras", "meta")):
            raise ParameterTypeError(f"result must be a SimulationResult, got {type(result).__name__}")
        rec = self.record()
        steps = rec.get("wheel_torque_peak", np.zeros((0,))).shape[0]
        if steps != result.steps or result.N != self.N:
            raise DimensionError(f"the plant recorded {steps} steps of {self.N} robots, the result has "
                                 f"{result.steps} steps of {result.N}")  # fmt: skip
        result.extras.update(rec)
        result.meta["physics"] = self.summary()
        return result


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions ``(w, x, y, z)``."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])  # fmt: skip


# ----------------------------------------------------------------------------- fixed-time agents on poses
class ChainedPosePlant:
    """Chained-form unicycle agents (state ``(theta, omega, q2, q3)``, input ``(u1, u2)``) on a team plant of poses.

    Over a sample ``[t_k, t_k + T)`` robot ``i`` receives the held command

    - ``v = u2 + q2 omega`` at ``t_k`` (the speed the chained input asks for,
      :func:`~dmpc.fixedtime.chained.robot_inputs`), clipped to ``v_max``;
    - ``omega_cmd = omega + T u1 / 2``, the mean over the sample of the dynamic
      extension's ``omega`` (so the heading advances exactly as in the chained model);

    the pose plant moves the robot, and the new chained state is
    ``pose_to_chained(pose, omega_next)``.  With ``omega="measured"``
    (default) ``omega_next`` is the robot's yaw rate at ``t_k + T`` as a gyro
    reads it (the pose plant's ``yaw_rates()``; a plant without one follows its
    command exactly, so its reading is ``omega_cmd``).  With ``omega="command"``
    it is ``omega + T u1``: the dynamic extension (2.49) as an integrator in
    the controller's software, exact on the chained model but open loop on a
    robot: when the robot cannot turn as fast as commanded (servo lag, torque
    or wheel-speed limits) the integrator winds up.  The chained model proper
    keeps ``u2`` (not ``v``) constant within a sample; holding ``(v, omega)``
    is what a robot driven at 10 Hz does.

    ``lateral_offsets`` places robot ``i`` a constant distance ``b_i`` to the
    left of its virtual chained point (``b_i < 0``: to the right), in the
    body frame: the chained offset ``(0, 0, -b_i, 0)``, the only constant
    chained offset the dynamics (2.49) keep (a formation of the consensus
    protocol, which has no offsets of its own).  The robot then drives
    ``v - b_i omega`` at the same turn rate.

    Parameters
    ----------
    pose_plant : Plant
        A team plant of unicycle poses (N states (3,), N inputs ``(v, omega)``),
        e.g. :class:`MuJoCoPlant` or ``AgentPlants([UnicyclePlant()] * N)``.
    v_max : float, optional
        Speed cap, m/s (the protocol's ``v_max``; none by default).
    lateral_offsets : array_like, shape (N,), optional
        ``b_i``, m (default zero).
    omega : {"measured", "command"}
        Where the chained state's ``omega`` comes from (see above).

    Raises
    ------
    ParameterError
        ``pose_plant`` without ``step``, a non-positive ``v_max``, non-finite offsets, an unknown ``omega``.
    """

    n = 4
    m = 2

    def __init__(
        self, pose_plant: Any, v_max: float | None = None, lateral_offsets: object = None, omega: str = "measured"
    ) -> None:
        self.omega = choice("omega", omega, OMEGA_SOURCES)
        if not callable(getattr(pose_plant, "step", None)):
            raise ParameterError(f"pose_plant must have a step(t, dt, x, u) method, got {type(pose_plant).__name__}")
        self.pose_plant = pose_plant
        self.v_max = None if v_max is None else positive_float("v_max", v_max)
        self.lateral_offsets = None
        if lateral_offsets is not None:
            off = numbers("lateral_offsets", lateral_offsets, "(N,)").reshape(-1)
            if not np.all(np.isfinite(off)):
                raise ParameterError(f"lateral_offsets must be finite, got {lateral_offsets!r}")
            self.lateral_offsets = off

    def _offsets(self, N: int) -> np.ndarray:
        if self.lateral_offsets is None:
            return np.zeros(N)
        if self.lateral_offsets.shape != (N,):
            raise DimensionError(f"lateral_offsets has {self.lateral_offsets.size} entries for {N} robots")
        return self.lateral_offsets

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Return the chained states at ``t + dt`` (see the class docstring); ``x`` (4,) and ``u`` (2,) per robot."""
        xs, us = team_step_arrays(x, u, len(x) if isinstance(x, (Sequence, np.ndarray)) else -1)
        if any(r.shape != (4,) for r in xs) or any(r.shape != (2,) for r in us):
            raise DimensionError("x must be chained states (4,) and u chained inputs (2,), one per robot")
        Z, U = np.array(xs).reshape(-1, 4), np.array(us).reshape(-1, 2)
        dt = step_length(dt)
        N = Z.shape[0]
        b = self._offsets(N)
        bad = ~(np.all(np.isfinite(Z), axis=1) & np.all(np.isfinite(U), axis=1))
        Z0, U0 = np.where(bad[:, None], 0.0, Z), np.where(bad[:, None], 0.0, U)
        pose, omega = chained_to_pose(Z0)
        v = U0[:, 1] + Z0[:, 2] * Z0[:, 1]
        if self.v_max is not None:
            v = np.clip(v, -self.v_max, self.v_max)
        w_cmd = omega + 0.5 * dt * U0[:, 0]
        normal = np.column_stack([-np.sin(pose[:, 2]), np.cos(pose[:, 2]), np.zeros(N)])
        robots = pose + b[:, None] * normal
        cmd = np.column_stack([v - b * w_cmd, w_cmd])
        cmd[bad] = 0.0
        moved = np.array(self.pose_plant.step(t, dt, list(robots), list(cmd)), dtype=float).reshape(N, 3)
        normal = np.column_stack([-np.sin(moved[:, 2]), np.cos(moved[:, 2]), np.zeros(N)])
        virtual = moved - b[:, None] * normal
        if self.omega == "command":
            omega_next = omega + dt * U0[:, 0]
        else:  # a gyro: the pose plant's yaw rate at t + dt, or the held command on a plant that has none
            rates = getattr(self.pose_plant, "yaw_rates", None)
            omega_next = np.asarray(rates(), dtype=float).reshape(N) if callable(rates) else w_cmd
        out = np.full((N, 4), np.nan)
        ok = ~bad & np.all(np.isfinite(virtual), axis=1)
        if ok.any():
            out[ok] = pose_to_chained(virtual[ok], omega_next[ok])
        return [row.copy() for row in out]

    def describe(self) -> dict[str, Any]:
        """JSON-able description, with the pose plant's."""
        return {
            "type": "ChainedPosePlant",
            "plant": (self.pose_plant.describe() or {}).get("plant", "kinematic")
            if callable(getattr(self.pose_plant, "describe", None)) else "unknown",
            "command": "(v, omega) held over the sample: v = u2 + q2 omega at t_k (clipped to v_max), omega at the "
            "middle of the sample; omega of the chained state is the dynamic extension's (commanded)",
            "v_max": self.v_max,
            "omega": self.omega,
            "lateral_offsets": None if self.lateral_offsets is None else self.lateral_offsets.tolist(),
            "pose_plant": self.pose_plant.describe() if callable(getattr(self.pose_plant, "describe", None)) else None,
        }  # fmt: skip
