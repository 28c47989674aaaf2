"""The Minilab robot as named parameters, its differential drive and its MJCF model (MuJoCo).

Every physical quantity of the model is a field of :class:`MinilabParams`.
The thesis (section 5.2, the Enova Robotics Minilab) gives the body, the mass,
the load capacity, the speeds and the motors; everything else is **assumed**
and marked so in :data:`SOURCES` (and in ``docs/physics.md``):

=======================  ================  ==========================================
field                    default           source
=======================  ================  ==========================================
``length``               0.409 m           thesis
``width``                0.364 m           thesis
``height``               0.231 m           thesis
``mass``                 11.5 kg           thesis (robot without load)
``payload``              0 kg              thesis gives the capacity, 3 kg
``max_speed``            1.5 m/s           thesis (``safety_speed`` 0.8 m/s: thesis)
``motor_voltage``        12 V              thesis (recorded; the model limits torque and speed)
``motor_torque``         0.07 N m          thesis (rated torque, used as the torque limit)
``motor_speed``          3000 rpm          thesis (used as the motor speed limit)
``wheel_radius``         0.075 m           assumed
``track_width``          0.30 m            assumed (wheel centres, inside the 0.364 m body)
``gear_ratio``           15.7              assumed: 3000 rpm through it gives 1.5 m/s
``gear_efficiency``      0.8               assumed
``rotor_inertia``        5e-6 kg m^2       assumed (small 12 V DC motor)
``wheel_mass``           0.5 kg            assumed (part of ``mass``)
``wheel_width``          0.04 m            assumed
``wheel_damping``        0.01 N m s/rad    assumed (viscous loss of gearbox and bearing)
``friction``             0.8               assumed (rubber tyre on a lab floor)
``caster_radius``        0.03 m            assumed (a frictionless ball: a swivel caster idealised)
``caster_offset``        0.15 m            assumed (caster behind the axle)
``com_offset``           0.04 m            assumed (centre of mass behind the axle)
``clearance``            0.03 m            assumed (chassis above the floor)
``servo_kp``             2.0 N m s/rad     assumed (Roboteq closed-loop speed mode, PI)
``servo_ki``             20 N m/rad        assumed
=======================  ================  ==========================================

Derived: the torque limit at a wheel ``tau_max = motor_torque * gear_ratio *
gear_efficiency`` (0.88 N m), the wheel speed limit ``w_max = motor_speed *
2 pi / 60 / gear_ratio`` (20.0 rad/s, i.e. ``r w_max`` = 1.5 m/s) and the
largest acceleration ``2 tau_max / (r m_eff)`` (:meth:`MinilabParams.max_acceleration`).

The differential drive (what the robot's Roboteq controller does with a
``(v, omega)`` command): wheel speeds ``w_R = (v + omega b / 2) / r``,
``w_L = (v - omega b / 2) / r`` (:func:`wheel_speeds`), and back
(:func:`body_speeds`).  :func:`minilab_mjcf` writes a MuJoCo world holding a
team of these robots; it needs only numpy (MuJoCo loads the text,
:mod:`dmpc.plants.mujoco`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from ..errors import DimensionError, ParameterError

__all__ = ["SOURCES", "MinilabParams", "body_speeds", "minilab_mjcf", "wheel_speeds"]

#: Where each parameter comes from: ``"thesis"`` or ``"assumed: <why>"``.
SOURCES: dict[str, str] = {
    "length": "thesis (0.409 m)",
    "width": "thesis (0.364 m)",
    "height": "thesis (0.231 m)",
    "mass": "thesis (11.5 kg)",
    "payload": "thesis gives the load capacity (3 kg); the load carried is a choice (default none)",
    "payload_capacity": "thesis (3 kg)",
    "max_speed": "thesis (1.5 m/s)",
    "safety_speed": "thesis (0.8 m/s safety cap, the controllers' bound)",
    "motor_voltage": "thesis (12 V DC motors); recorded, the model limits torque and speed",
    "motor_torque": "thesis (0.07 N m); taken as the torque limit of the motor (the drive's current limit)",
    "motor_speed": "thesis (3000 rpm); taken as the speed limit of the motor",
    "wheel_radius": "assumed (0.075 m)",
    "track_width": "assumed (0.30 m between the wheel centres, inside the 0.364 m body)",
    "gear_ratio": "assumed: 3000 rpm at the motor gives the stated 1.5 m/s at the wheel (r w_motor / v_max)",
    "gear_efficiency": "assumed (0.8)",
    "rotor_inertia": "assumed (5e-6 kg m^2, a small 12 V DC motor)",
    "wheel_mass": "assumed (0.5 kg each, part of the 11.5 kg)",
    "wheel_width": "assumed (0.04 m)",
    "wheel_damping": "assumed (0.01 N m s/rad viscous loss of gearbox and bearing, at the wheel)",
    "friction": "assumed (0.8, rubber tyre on a lab floor)",
    "caster_radius": "assumed (0.03 m ball, a swivel caster idealised as frictionless)",
    "caster_offset": "assumed (0.15 m behind the axle)",
    "com_offset": "assumed (centre of mass 0.04 m behind the axle, between axle and caster)",
    "clearance": "assumed (0.03 m between floor and chassis)",
    "servo_kp": "assumed (2.0 N m s/rad, the drive's closed-loop speed mode, proportional)",
    "servo_ki": "assumed (20 N m/rad, integral)",
}


@dataclass(frozen=True)
class MinilabParams:
    """Physical parameters of one Minilab (SI units; see the module docstring for the sources).

    Attributes
    ----------
    length, width, height : float
        Body dimensions, m.
    mass : float
        Robot mass without load, kg (wheels included).
    payload : float
        Load carried on the chassis, kg (``0 <= payload <= payload_capacity``).
    payload_capacity : float
        Largest load, kg.
    max_speed : float
        Top speed, m/s (the wheel speed limit through the gear, checked against the motor).
    safety_speed : float
        Safety cap of the controllers, m/s.
    motor_voltage : float
        Supply voltage, V (recorded).
    motor_torque : float
        Motor torque limit, N m (at the motor shaft).
    motor_speed : float
        Motor speed limit, rpm.
    wheel_radius, track_width, wheel_width : float
        Wheel radius ``r``, distance ``b`` between the wheel centres, tyre width; m.
    gear_ratio, gear_efficiency : float
        Motor-to-wheel reduction and its efficiency (0, 1].
    rotor_inertia : float
        Motor rotor inertia, kg m^2 (reflected to the wheel as ``gear_ratio^2 rotor_inertia``).
    wheel_mass : float
        Mass of one wheel, kg.
    wheel_damping : float
        Viscous friction at each wheel joint, N m s/rad.
    friction : float
        Tyre-floor sliding friction coefficient.
    caster_radius, caster_offset, com_offset, clearance : float
        Caster ball radius, its distance behind the axle, the chassis centre of
        mass behind the axle, the chassis height above the floor; m.
    servo_kp, servo_ki : float
        Gains of the wheel velocity servo (PI on the wheel speed, torque at the wheel):
        N m s/rad and N m/rad.

    Raises
    ------
    ParameterError
        A non-positive mass, radius, length, gear or gain, a payload beyond the
        capacity, an efficiency outside (0, 1], a top speed the motor cannot
        reach, a track wider than the body or a centre of mass outside the
        wheels-caster support (each message names the parameter).
    """

    length: float = 0.409
    width: float = 0.364
    height: float = 0.231
    mass: float = 11.5
    payload: float = 0.0
    payload_capacity: float = 3.0
    max_speed: float = 1.5
    safety_speed: float = 0.8
    motor_voltage: float = 12.0
    motor_torque: float = 0.07
    motor_speed: float = 3000.0
    wheel_radius: float = 0.075
    track_width: float = 0.30
    gear_ratio: float = 15.7
    gear_efficiency: float = 0.8
    rotor_inertia: float = 5e-6
    wheel_mass: float = 0.5
    wheel_width: float = 0.04
    wheel_damping: float = 0.01
    friction: float = 0.8
    caster_radius: float = 0.03
    caster_offset: float = 0.15
    com_offset: float = 0.04
    clearance: float = 0.03
    servo_kp: float = 2.0
    servo_ki: float = 20.0

    def __post_init__(self) -> None:
        nonnegative = {"payload", "rotor_inertia", "wheel_damping", "com_offset", "servo_ki"}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ParameterError(f"{f.name} must be a number, got {value!r}")
            try:
                value = float(value)
            except OverflowError:
                value = math.inf
            if not math.isfinite(value):
                raise ParameterError(f"{f.name} must be finite, got {getattr(self, f.name)!r}")
            if value < 0 or (value == 0 and f.name not in nonnegative):
                kind = "non-negative" if f.name in nonnegative else "positive"
                raise ParameterError(f"{f.name} must be {kind}, got {value!r}")
            object.__setattr__(self, f.name, value)
        if self.payload > self.payload_capacity:
            raise ParameterError(
                f"payload = {self.payload:g} kg exceeds the payload_capacity {self.payload_capacity:g} kg"
            )
        if self.gear_efficiency > 1:
            raise ParameterError(f"gear_efficiency must be in (0, 1], got {self.gear_efficiency:g}")
        if 2 * self.wheel_mass >= self.mass:
            raise ParameterError(f"wheel_mass = {self.wheel_mass:g} kg: two wheels must weigh less than mass")
        if self.safety_speed > self.max_speed:
            raise ParameterError(f"safety_speed = {self.safety_speed:g} m/s exceeds max_speed {self.max_speed:g} m/s")
        reach = self.wheel_radius * self.motor_speed * 2 * math.pi / 60 / self.gear_ratio
        if self.max_speed > reach * (1 + 1e-6):
            raise ParameterError(f"max_speed = {self.max_speed:g} m/s is beyond what the motor gives through the gear "
                                 f"({reach:.3g} m/s = r * motor_speed / gear_ratio)")  # fmt: skip
        if self.track_width + self.wheel_width > self.width + 1e-9:
            raise ParameterError(f"track_width = {self.track_width:g} m plus the wheel_width does not fit in the "
                                 f"width {self.width:g} m")  # fmt: skip
        if self.caster_radius > self.wheel_radius:
            raise ParameterError("caster_radius must not exceed wheel_radius (the chassis would tilt)")
        if self.clearance >= self.height or self.clearance < 0:
            raise ParameterError(f"clearance must be in [0, height), got {self.clearance:g}")
        if not self.com_offset < self.caster_offset:
            raise ParameterError("com_offset must lie between the axle and the caster (com_offset < caster_offset)")
        if self.caster_offset > self.length / 2 + self.com_offset:
            raise ParameterError("caster_offset puts the caster outside the body")

    # ------------------------------------------------------------------ derived quantities
    @property
    def wheel_torque_limit(self) -> float:
        """Largest torque at one wheel, N m: ``motor_torque * gear_ratio * gear_efficiency``."""
        return self.motor_torque * self.gear_ratio * self.gear_efficiency

    @property
    def wheel_speed_limit(self) -> float:
        """Largest wheel speed, rad/s: ``max_speed / wheel_radius`` (within the motor's speed through the gear)."""
        return self.max_speed / self.wheel_radius

    @property
    def total_mass(self) -> float:
        """Robot plus payload, kg."""
        return self.mass + self.payload

    @property
    def wheel_inertia(self) -> float:
        """Spin inertia of one wheel, kg m^2 (a uniform disc)."""
        return 0.5 * self.wheel_mass * self.wheel_radius**2

    @property
    def reflected_inertia(self) -> float:
        """Rotor inertia seen at a wheel, kg m^2: ``gear_ratio^2 rotor_inertia`` (MuJoCo's joint armature)."""
        return self.gear_ratio**2 * self.rotor_inertia

    def max_acceleration(self) -> float:
        """Largest forward acceleration, m/s^2: both wheels at the torque limit, ``2 tau_max / (r m_eff)``.

        ``m_eff = total_mass + 2 (wheel_inertia + reflected_inertia) / r^2``;
        rolling losses and the wheel damping only lower it.
        """
        r = self.wheel_radius
        m_eff = self.total_mass + 2 * (self.wheel_inertia + self.reflected_inertia) / r**2
        return 2 * self.wheel_torque_limit / (r * m_eff)

    def describe(self) -> dict[str, Any]:
        """Every parameter and the derived limits (JSON-able), with the sources."""
        return {
            **asdict(self),
            "derived": {
                "wheel_torque_limit_Nm": self.wheel_torque_limit,
                "wheel_speed_limit_rad_s": self.wheel_speed_limit,
                "max_acceleration_m_s2": self.max_acceleration(),
                "total_mass_kg": self.total_mass,
                "reflected_inertia_kg_m2": self.reflected_inertia,
            },
            "sources": dict(SOURCES),
        }


# ----------------------------------------------------------------------------- differential drive
def wheel_speeds(v: object, omega: object, params: MinilabParams) -> np.ndarray:
    """Wheel speeds ``(w_L, w_R)`` (rad/s) of body speeds ``(v, omega)`` (m/s, rad/s).

    Parameters
    ----------
    v, omega : array_like, shape (...)
        Forward speed, m/s, and turn rate, rad/s.
    params : MinilabParams
        Wheel radius ``r`` and track width ``b``.

    Returns
    -------
    numpy.ndarray, shape (..., 2)
        ``w_L = (v - omega b / 2) / r``, ``w_R = (v + omega b / 2) / r``.
    """
    v, omega = np.broadcast_arrays(np.asarray(v, dtype=float), np.asarray(omega, dtype=float))
    half = 0.5 * params.track_width * omega
    return np.stack([(v - half), (v + half)], axis=-1) / params.wheel_radius


def body_speeds(w: object, params: MinilabParams) -> tuple[np.ndarray, np.ndarray]:
    """Body speeds ``(v, omega)`` of wheel speeds ``(w_L, w_R)``: the inverse of :func:`wheel_speeds`.

    Parameters
    ----------
    w : array_like, shape (..., 2)
        Wheel speeds ``(w_L, w_R)``, rad/s.
    params : MinilabParams
        Wheel radius and track width.

    Returns
    -------
    v : numpy.ndarray, shape (...)
        ``r (w_R + w_L) / 2``, m/s.
    omega : numpy.ndarray, shape (...)
        ``r (w_R - w_L) / b``, rad/s.
    """
    arr = np.asarray(w, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise DimensionError(f"w must have shape (..., 2) (left, right), got shape {arr.shape}")
    r = params.wheel_radius
    return r * (arr[..., 1] + arr[..., 0]) / 2, r * (arr[..., 1] - arr[..., 0]) / params.track_width


# ----------------------------------------------------------------------------- MJCF
def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _robot(i: int, pose: np.ndarray, p: MinilabParams) -> str:
    """Return the MJCF body of robot ``i`` at ``pose`` (x, y, theta): chassis, caster, two driven wheels."""
    r, b = p.wheel_radius, p.track_width
    x, y, th = (float(c) for c in pose)
    # Body frame: origin on the axle midpoint, x forward, z up; the axle is at height r.
    chassis_h = p.height - p.clearance
    chassis_z = p.clearance + chassis_h / 2 - r
    chassis_mass = p.mass - 2 * p.wheel_mass
    caster_z = p.caster_radius - r
    hue = (0.15 + 0.7 * ((i * 0.37) % 1.0), 0.45, 0.85 - 0.5 * ((i * 0.37) % 1.0))
    rgba = _f(*hue, 1.0)
    spin_j = p.wheel_inertia
    side_j = p.wheel_mass * (3 * r**2 + p.wheel_width**2) / 12
    wheels = []
    for side, sign in (("left", 1.0), ("right", -1.0)):
        wheels.append(
            f'      <body name="robot{i}_{side}_wheel" pos="0 {_f(sign * b / 2)} 0">\n'
            f'        <inertial pos="0 0 0" mass="{_f(p.wheel_mass)}" diaginertia="{_f(side_j, spin_j, side_j)}"/>\n'
            f'        <joint name="robot{i}_{side}" type="hinge" axis="0 1 0" damping="{_f(p.wheel_damping)}" '
            f'armature="{_f(p.reflected_inertia)}"/>\n'
            # the contact: one point under the wheel centre (a sphere of the tyre's radius touching only the floor)
            f'        <geom name="robot{i}_{side}_tyre" type="sphere" size="{_f(r)}" contype="2" conaffinity="0" '
            f'friction="{_f(p.friction)} 0.005 0.0001" group="3" rgba="0 0 0 0"/>\n'
            f'        <geom name="robot{i}_{side}_rim" type="cylinder" size="{_f(r, p.wheel_width / 2)}" zaxis="0 1 0" '
            f'contype="0" conaffinity="0" mass="0" rgba="0.1 0.1 0.1 1"/>\n'
            f"      </body>"
        )
    payload = ""
    if p.payload > 0:
        payload = (f'      <geom name="robot{i}_payload" type="box" size="{_f(0.1, 0.1, 0.02)}" '
                   f'pos="{_f(-p.com_offset, 0, chassis_z + chassis_h / 2 + 0.02)}" mass="{_f(p.payload)}" '
                   f'contype="0" conaffinity="0" rgba="0.8 0.6 0.2 1"/>\n')  # fmt: skip
    hubs = "".join(f'      <site name="robot{i}_{side}_hub" pos="0 {_f(sign * b / 2)} 0" size="0.005"/>\n'
                   for side, sign in (("left", 1.0), ("right", -1.0)))  # fmt: skip
    return (
        f'    <body name="robot{i}" pos="{_f(x, y, r)}" euler="0 0 {_f(th)}">\n'
        f'      <freejoint name="robot{i}_root"/>\n'
        f"{hubs}"
        f'      <geom name="robot{i}_chassis" type="box" size="{_f(p.length / 2, p.width / 2, chassis_h / 2)}" '
        f'pos="{_f(-p.com_offset, 0, chassis_z)}" mass="{_f(chassis_mass)}" rgba="{rgba}"/>\n'
        f'      <geom name="robot{i}_caster" type="sphere" size="{_f(p.caster_radius)}" '
        f'pos="{_f(-p.caster_offset, 0, caster_z)}" mass="0.05" contype="2" conaffinity="0" priority="1" condim="1" '
        'friction="0 0 0" rgba="0.3 0.3 0.3 1"/>\n'
        f"{payload}" + "\n".join(wheels) + "\n    </body>\n"
    )


def minilab_mjcf(
    poses: object,
    params: MinilabParams | None = None,
    *,
    timestep: float = 1e-3,
    floor_size: float = 50.0,
) -> str:
    """Return the MJCF text of a flat floor holding one Minilab per pose.

    Robot ``i`` is the body ``robot{i}`` (free joint ``robot{i}_root``) with the
    hinge joints ``robot{i}_left`` and ``robot{i}_right`` (axis: the body's
    ``+y``, so positive speeds drive forward) driven by the torque actuators of
    the same names (``ctrlrange`` = the wheel torque limit); the geoms are
    ``robot{i}_chassis`` (the 0.409 m x 0.364 m body, what touches other
    robots), ``robot{i}_caster`` (a frictionless ball) and the tyres
    ``robot{i}_left_tyre``, ``robot{i}_right_tyre`` (one contact point under
    each wheel centre; they touch only the floor).  The velocimeters
    ``robot{i}_left_hub``, ``robot{i}_right_hub`` read the chassis velocity at
    the wheel centres in the chassis frame (forward, lateral, up).

    Parameters
    ----------
    poses : array_like, shape (N, 3)
        Start poses ``(x, y, theta)`` (m, m, rad); the axle midpoint is placed at ``(x, y)``.
    params : MinilabParams, optional
        The robot (default: :class:`MinilabParams` defaults).
    timestep : float
        Physics step, s (default 1e-3: 1 kHz).
    floor_size : float
        Half side of the floor, m.

    Returns
    -------
    str
        The MJCF document (MuJoCo's ``MjModel.from_xml_string`` reads it).

    Raises
    ------
    DimensionError
        ``poses`` not (N, 3) with N >= 1.
    ParameterError
        Non-finite poses, a non-positive ``timestep`` or ``floor_size``.
    """
    p = params or MinilabParams()
    if not isinstance(p, MinilabParams):
        raise ParameterError(f"params must be a MinilabParams, got {type(p).__name__}")
    arr = np.asarray(poses, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] < 1:
        raise DimensionError(f"poses must have shape (N, 3) with N >= 1, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ParameterError("poses must be finite")
    for name, value in (("timestep", timestep), ("floor_size", floor_size)):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ParameterError(f"{name} must be a positive number, got {value!r}")
    tau = p.wheel_torque_limit
    actuators = "".join(
        f'    <motor name="robot{i}_{side}" joint="robot{i}_{side}" gear="1" ctrllimited="true" '
        f'ctrlrange="{_f(-tau, tau)}"/>\n'
        for i in range(arr.shape[0])
        for side in ("left", "right")
    )
    robots = "".join(_robot(i, pose, p) for i, pose in enumerate(arr))
    sensors = "".join(
        f'    <velocimeter name="robot{i}_{side}_hub" site="robot{i}_{side}_hub"/>\n'
        for i in range(arr.shape[0])
        for side in ("left", "right")
    )
    # Contact softness: time constant 5 ms (>= 2 physics steps at 1 kHz), critically damped.
    return (
        '<mujoco model="minilab-team">\n'
        f'  <option timestep="{_f(timestep)}" integrator="implicitfast" cone="elliptic"/>\n'
        '  <default><geom solref="0.005 1" solimp="0.95 0.99 0.001"/></default>\n'
        "  <worldbody>\n"
        f'    <geom name="floor" type="plane" size="{_f(floor_size, floor_size, 0.1)}" contype="1" conaffinity="3" '
        f'friction="{_f(p.friction)} '
        '0.005 0.0001" rgba="0.85 0.85 0.85 1"/>\n'
        f"{robots}"
        "  </worldbody>\n"
        "  <actuator>\n"
        f"{actuators}"
        "  </actuator>\n"
        "  <sensor>\n"
        f"{sensors}"
        "  </sensor>\n"
        "</mujoco>\n"
    )
