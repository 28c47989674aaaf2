"""Robots in physics: the chapter 5 experiments with the kinematic plant and in MuJoCo, side by side.

Every scenario runs each controller twice through :func:`dmpc.simulate`, the
only difference being the plant:

- ``kinematic``: the exact unicycle arcs with the 10 Hz command ``(v, omega)``
  held over each sample (``AgentPlants([UnicyclePlant()] * N)``);
- ``mujoco``: one MuJoCo world of Minilab robots (:class:`~dmpc.plants.mujoco.MuJoCoPlant`,
  1 kHz physics, wheel velocity servos with torque saturation, odometry feedback).

The bounded fixed-time agents drive both plants through
:class:`~dmpc.plants.twist.TwistPlant`, the thesis's chained-form agents through
:class:`~dmpc.plants.mujoco.ChainedPosePlant` (their held ``(v, omega)``
command is the same on both), so the difference between the two runs of a
controller is the physics alone.

* ``physics-track`` -- one robot on the line-plus-circle path of thesis 5.4.1
  (from ``(-2, -2, 0)``): the NMPC solved by IPOPT (``nmpc``) and by its
  real-time iteration (``nmpc-rti``, ``UnicycleNMPC(method="rti")``) and the
  bounded fixed-time tracker (``fixed-time``, :class:`~dmpc.fixedtime.BoundedUnicycleTracking`)
  at 10 Hz within ``|v| <= 0.8 m/s``, ``|omega| <= 2 rad/s``; the thesis's tracker
  (2.54) is the optional controller ``fixed-time-thesis``;
* ``physics-leader-follower`` -- the 5.4.2 team: a virtual leader on a circle
  (``v = 0.2 m/s``, ``omega = 0.8 rad/s``) and two followers from
  ``(-1, -1)`` and ``(1, 1)``; the NMPC formation and the bounded fixed-time
  consensus (``fixed-time``, :class:`~dmpc.fixedtime.BoundedUnicycleProtocol`) on the
  same world-frame offsets; the thesis's chained consensus protocol (body-frame lateral
  offsets, :class:`~dmpc.plants.mujoco.ChainedPosePlant`) is the optional ``fixed-time-thesis``;
* ``physics-swap`` -- the six-robot swap of ``unicycle-swap`` with and without
  collision avoidance; in MuJoCo the contacts between robots are read from the
  contact list of the engine.

Every result's ``meta["plant_name"]`` is ``"kinematic"`` or ``"mujoco"``
(``meta["plant"]`` describes the plant, with every model parameter for
MuJoCo); ``extras`` hold ``robot_pose`` (K, N, 3) -- where the robots really
were (MuJoCo's ground truth) --, ``target`` (K, N, 2), ``position_error``
(K,) and, for MuJoCo, the physics record of
:meth:`~dmpc.plants.mujoco.MuJoCoPlant.record` (wheel torques, slip,
contacts, odometry).  ``meta["comparison"]`` holds the measures of every run
of the scenario and the kinematic-physical gap of every controller
(:func:`compare`).

CasADi and MuJoCo are imported only when a scenario runs
(``pip install 'dmpc[nmpc,physics]'``).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from ..errors import GainConditionWarning, ParameterError
from ..metrics import settling_time
from .nmpc_unicycle import _controller, _nmpc_params
from .references import LINE_CIRCLE_PARAMS, line_circle_pose, line_circle_state
from .registry import Param, register
from .unicycle_swap import SWAP_PARAMS, close_pairs, swap_controller, swap_start

__all__ = [
    "LF_LATERAL_OFFSETS",
    "LF_OFFSETS",
    "LF_X0",
    "PLANTS",
    "SUMMARY_DEFINITIONS",
    "TRACK_CONTROLLERS",
    "compare",
    "footprint_overlaps",
    "leader_circle",
    "run_leader_follower",
    "run_swap_physics",
    "run_track",
]

PLANTS = ("kinematic", "mujoco")
#: Follower start poses of 5.4.2 (x, y in m, heading in rad; the headings are not in the text: 0 assumed).
LF_X0 = ((-1.0, -1.0, 0.0), (1.0, 1.0, 0.0))
#: NMPC formation offsets from the leader, world frame (m): follower 1 below, follower 2 above it at t = 0.
LF_OFFSETS = ((0.0, -0.4), (0.0, 0.4))
#: Consensus formation: lateral offsets in the leader's body frame (m, left positive); the same slots at t = 0.
LF_LATERAL_OFFSETS = (-0.4, 0.4)


def _physics_params() -> list[Param]:
    """Return the plant settings every physics scenario exposes."""
    return [
        Param("plants", "choices", list(PLANTS), "plants to run every controller on", choices=PLANTS),
        Param("timestep", "float", 1e-3, "physics step, s (1 kHz)"),
        Param("feedback", "choice", "odometry", "poses the controllers receive", choices=("odometry", "truth")),
        Param("encoder_cpr", "int", 31400, "encoder counts per wheel turn (500 lines x4 x gear 15.7), 0: ideal"),
        Param("pose_noise", "float", 0.0, "standard deviation of the noise on the returned poses, m and rad"),
        Param("payload", "float", 0.0, "load on each robot, kg (capacity 3 kg)"),
        Param("friction", "float", 0.8, "tyre-floor friction coefficient"),
        Param("physics_seed", "int", 0, "seed of the pose noise"),
        Param(
            "omega_feedback",
            "choice",
            "measured",
            "fixed-time agents: omega of the chained state, the dynamic extension's command or the measured yaw rate",
            choices=("command", "measured"),
        ),
    ]


def _model(p: Mapping[str, Any]) -> Any:
    from ..plants.minilab import MinilabParams

    return MinilabParams(payload=float(p["payload"]), friction=float(p["friction"]))


def _pose_plant(p: Mapping[str, Any], kind: str, N: int, T: float) -> tuple[Any, Any]:
    """Return ``(pose plant, MuJoCoPlant or None)`` of plant ``kind`` for ``N`` robots."""
    from ..plants.base import AgentPlants
    from ..plants.unicycle import UnicyclePlant

    if kind == "kinematic":
        return AgentPlants([UnicyclePlant()] * N), None
    from ..plants.mujoco import MuJoCoPlant

    cpr = p["encoder_cpr"] or None
    mj = MuJoCoPlant(N, _model(p), timestep=float(p["timestep"]), control_period=T, feedback=p["feedback"],
                     encoder_cpr=cpr, pose_noise=float(p["pose_noise"]), seed=int(p["physics_seed"]))  # fmt: skip
    return mj, mj


def _label(controller: str, kind: str) -> str:
    return f"{controller}-{kind}"


class _TimedPlant:
    """A team plant that records the wall time of every ``step`` and forwards everything else to ``plant``."""

    def __init__(self, plant: Any) -> None:
        self.plant = plant
        self.step_times: list[float] = []
        self.step_cpu_times: list[float] = []

    def step(self, t: float, dt: float, x: Sequence[np.ndarray], u: Sequence[np.ndarray]) -> list[np.ndarray]:
        start, cpu = time.perf_counter(), time.process_time()
        out = self.plant.step(t, dt, x, u)
        self.step_cpu_times.append(time.process_time() - cpu)
        self.step_times.append(time.perf_counter() - start)
        return out

    def __getattr__(self, name: str) -> Any:
        if name == "plant":  # not built yet (copy, pickle): no recursion
            raise AttributeError(name)
        return getattr(self.plant, name)


def _median_ms(values: Sequence[float] | np.ndarray) -> float | None:
    arr = np.asarray(values, dtype=float)
    return float(np.median(arr) * 1e3) if arr.size else None


def _timing(res: Any, wall: float, cpu: float, plant: _TimedPlant) -> dict[str, Any]:
    """Wall and CPU times of one run (JSON-able): the whole run, and per control step the plant and the controllers.

    ``plant_step_median_ms`` (``_cpu_ms``): median over the control steps of the wall (CPU) time of the pose
    plant's ``step`` (the kinematic arcs, or the 100 MuJoCo steps of a 10 Hz sample with the servos and the
    record); ``controllers_median_ms``: median over the steps of the summed solve times of the agents
    (``result.solve_time``, wall); ``per_step_ms`` (``cpu_per_step_ms``): the run's wall (CPU) time over its
    steps, the loop, messages and bookkeeping included.  CPU times are those of this process.
    """
    steps = max(int(res.steps), 1)
    plant_times = np.asarray(plant.step_times, dtype=float)
    solve = np.asarray(res.solve_time, dtype=float)
    per_step_solve = np.nansum(solve, axis=1) if solve.ndim == 2 else solve
    return {
        "wall_s": float(wall),
        "cpu_s": float(cpu),
        "steps": int(res.steps),
        "per_step_ms": float(wall / steps * 1e3),
        "cpu_per_step_ms": float(cpu / steps * 1e3),
        "plant_step_median_ms": _median_ms(plant_times),
        "plant_step_median_cpu_ms": _median_ms(plant.step_cpu_times),
        "plant_total_s": float(plant_times.sum()),
        "controllers_median_ms": _median_ms(per_step_solve),
        "note": "wall clock and process CPU time on the machine that ran it (shared, noisy)",
    }


# ----------------------------------------------------------------------------- measures
def _normals(theta: np.ndarray) -> np.ndarray:
    """Left unit normals (..., 2) of headings ``theta``."""
    return np.stack([-np.sin(theta), np.cos(theta)], axis=-1)


def _finish(res: Any, kind: str, mj: Any, robot_pose: np.ndarray, target: np.ndarray, *, model: Any,
            **meta: Any) -> Any:  # fmt: skip
    """Attach the physics record and the common extras; name the plant in the metadata."""
    if mj is not None:
        mj.attach(res)
        robot_pose = res.extras["true_pose"]
    res.extras["robot_pose"] = np.asarray(robot_pose, dtype=float)
    res.extras["target"] = np.asarray(target, dtype=float)
    err = np.linalg.norm(res.extras["robot_pose"][:, :, :2] - res.extras["target"], axis=2)
    res.extras["position_error"] = np.max(err, axis=1)
    res.meta.update(plant_name=kind, **meta)
    if mj is None:
        res.meta["physics"] = {}
        res.meta["plant_model"] = {
            "type": "kinematic unicycle",
            "integration": "exact arcs, (v, omega) held",
            "robot (not simulated: limits of the measures)": "Minilab",
            **model.describe(),
        }
    else:
        res.meta["plant_model"] = {"type": "MuJoCo Minilab", "timestep": mj.timestep, "feedback": mj.feedback,
                                   "encoder_cpr": mj.encoder_cpr, **model.describe()}  # fmt: skip
    return res


def _row(res: Any, tol: float) -> dict[str, Any]:
    """Return the measures of one run (errors on the robots' true positions)."""
    err = res.extras["position_error"]
    row: dict[str, Any] = {
        "plant": res.meta["plant_name"],
        "tol_m": tol,
        "settling_time_s": settling_time(res.t, err, tol),
        "final_error_m": float(err[-1]),
        "rms_error_m": float(np.sqrt(np.mean(err**2))),
        "peak_abs_v": float(np.nanmax(np.abs(res.extras["v_command"]))),
        "peak_abs_omega": float(np.nanmax(np.abs(res.extras["omega_command"]))),
        "input_energy": float(
            np.nansum(np.asarray(res.extras["v_command"]) ** 2 + np.asarray(res.extras["omega_command"]) ** 2)
            * float(res.T)
        ),
        "band_m": float(np.nanmax(err[res.t >= res.t[-1] - BAND_WINDOW_S])),
        "settling_bound": float(res.meta.get("settling_bound", np.nan)),
        "median_solve_ms": float(np.nanmedian(res.solve_time) * 1e3),
    }
    # How hard the command asks the motors: the largest change of the commanded speed between two samples, and the
    # share of the steps in which it changes by more than the motors give in one sample (a_max T).
    dv = np.abs(np.diff(np.asarray(res.extras["v_command"], dtype=float), axis=0))
    reach = _model_of(res).max_acceleration() * float(res.T)
    row["max_speed_step_m_s"] = float(np.nanmax(dv)) if dv.size else 0.0
    row["speed_steps_beyond_motor"] = float(np.mean(dv > reach)) if dv.size else 0.0
    if "wheel_speed" in res.extras:  # how far the wheels are from their set-points at the end of each sample
        r = _model_of(res).wheel_radius
        lag = r * (np.asarray(res.extras["wheel_speed"]) - np.asarray(res.extras["wheel_speed_command"]))
        row["wheel_lag_rms_m_s"] = float(np.sqrt(np.mean(lag**2)))
    pos = res.extras["robot_pose"][:, :, :2]
    if pos.shape[1] > 1:
        d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=3)
        d[:, np.arange(pos.shape[1]), np.arange(pos.shape[1])] = np.inf
        row["min_distance_m"] = float(np.min(d))
    phys = res.meta.get("physics") or {}
    for key in ("peak_wheel_torque_Nm", "saturated_share", "peak_wheel_slip_m_s", "peak_lateral_slip_m_s",
                "contact_steps", "odometry_drift_m"):  # fmt: skip
        if key in phys:
            row[key] = phys[key]
    if "contact_pairs" in phys:
        row["contact_pairs"] = len(phys["contact_pairs"])
    if "footprint_overlap_pairs" in res.meta:
        row["footprint_overlap_pairs"] = len(res.meta["footprint_overlap_pairs"])
    return row


def _model_of(res: Any) -> Any:
    """Return the Minilab model of a run (its recorded parameters in MuJoCo; the defaults for a kinematic run)."""
    from dataclasses import fields

    from ..plants.minilab import MinilabParams

    recorded = res.meta.get("plant_model") or {}
    names = {f.name for f in fields(MinilabParams)}
    return MinilabParams(**{k: v for k, v in recorded.items() if k in names})


def compare(results: Mapping[str, Any], tol: float) -> dict[str, Any]:
    """Return the measures of every run and, per controller, the gap between its kinematic and physical runs.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        Labelled ``"<controller>-<plant>"``, each with ``extras["robot_pose"]`` and ``"position_error"``.
    tol : float
        Settling tolerance on the position error, m.

    Returns
    -------
    dict
        ``runs``: label -> measures (:func:`_row`); ``gap``: controller ->
        ``max_position_gap_m`` and ``rms_position_gap_m`` (distance between the
        robots' true positions in the two runs, over the samples and robots) and
        the differences (physical minus kinematic) of settling time, final and
        RMS error.
    """
    runs = {label: _row(r, tol) for label, r in results.items()}
    gap: dict[str, dict[str, float]] = {}
    for label, r in results.items():
        if r.meta["plant_name"] != "mujoco":
            continue
        ctrl = label[: -len("-mujoco")]
        kin = results.get(_label(ctrl, "kinematic"))
        if kin is None:
            continue
        d = np.linalg.norm(r.extras["robot_pose"][:, :, :2] - kin.extras["robot_pose"][:, :, :2], axis=2)
        a, b = runs[label], runs[_label(ctrl, "kinematic")]
        gap[ctrl] = {
            "max_position_gap_m": float(np.max(d)),
            "rms_position_gap_m": float(np.sqrt(np.mean(d**2))),
            "settling_time_change_s": a["settling_time_s"] - b["settling_time_s"],
            "final_error_change_m": a["final_error_m"] - b["final_error_m"],
            "rms_error_change_m": a["rms_error_m"] - b["rms_error_m"],
        }
    return {"runs": runs, "gap": gap}


#: The band is the largest position error over the last this many seconds of a run.
BAND_WINDOW_S = 5.0

#: One-line definition of every measure of :func:`_row` (``meta["summary_definitions"]`` of every run).
SUMMARY_DEFINITIONS: dict[str, str] = {
    "tol_m": "settling tolerance on the position error of the robots' true positions, m",
    "settling_time_s": "first time after which the position error max_i ||p_i - target_i|| of the robots' true "
    "positions (MuJoCo: ground truth) stays <= tol_m, s; inf if never",
    "final_error_m": "position error max_i ||p_i - target_i|| (true positions) at the last sample, m",
    "rms_error_m": "root mean square over the samples of the position error max_i ||p_i - target_i||, m",
    "peak_abs_v": "largest commanded |v| over robots and steps, m/s",
    "peak_abs_omega": "largest commanded |omega| over robots and steps, rad/s",
    "input_energy": "T sum_k sum_i (v_i(k)^2 + omega_i(k)^2) of the commands (mixed units: m^2/s and rad^2/s)",
    "band_m": "largest position error max_i ||p_i - target_i|| over the last 5 s of the run, m",
    "settling_bound": "settling bound of the fixed-time law for this start, s (semi-global, with the limits; "
    "empty for the NMPC)",
    "median_solve_ms": "median wall time of one controller decision (NLP solve or protocol step) over steps and "
    "robots, ms",
    "max_speed_step_m_s": "largest change |v(k+1) - v(k)| of a robot's commanded speed between two samples, m/s",
    "speed_steps_beyond_motor": "share of the (sample, robot) commanded speed changes larger than the motors give "
    "in one sample, a_max T (a_max = 2 tau_max / (r m_eff))",
    "wheel_lag_rms_m_s": "RMS over samples, robots and wheels of r (w - w_ref), wheel rim speed minus its set-point "
    "at the end of each sample, m/s (MuJoCo)",
    "min_distance_m": "smallest distance between the true positions of two robots over the samples, m",
    "peak_wheel_torque_Nm": "largest |wheel torque| over physics steps, robots and wheels, N m (MuJoCo)",
    "saturated_share": "share of the physics steps, over robots and wheels, with the wheel torque at its limit "
    "(MuJoCo)",
    "peak_wheel_slip_m_s": "largest |r w - v_wheel| (rim speed minus the wheel centre's forward speed) over physics "
    "steps, robots and wheels, m/s (MuJoCo)",
    "peak_lateral_slip_m_s": "largest sideways speed of a wheel centre over physics steps and robots, m/s (MuJoCo)",
    "contact_steps": "physics steps with two robots touching, summed over the robot pairs (MuJoCo contact list)",
    "odometry_drift_m": "largest distance between a robot's odometry position and its true position at the end of "
    "a sample, m (MuJoCo)",
    "contact_pairs": "number of robot pairs that touched in some physics step (MuJoCo contact list)",
    "footprint_overlap_pairs": "number of robot pairs whose chassis rectangles overlapped at some sample",
}


def _annotate(out: dict[str, Any], tol: float) -> dict[str, Any]:
    table = compare(out, tol)
    for label, r in out.items():
        r.meta["comparison"] = table
        # a measure the run does not have (the NMPC's fixed-time bound: NaN) is not one of its extra columns
        r.meta["summary_extra"] = {k: v for k, v in table["runs"][label].items()
                                   if isinstance(v, (int, float)) and v == v}  # fmt: skip
        r.meta["summary_definitions"] = {
            k: SUMMARY_DEFINITIONS[k] for k in r.meta["summary_extra"] if k in SUMMARY_DEFINITIONS
        }
    return out


# ----------------------------------------------------------------------------- the two controller families
def _nmpc_run(p: Mapping[str, Any], kind: str, x0: np.ndarray, steps: int, label: str, *, radius: float | None,
              **team: Any) -> tuple[Any, Any]:  # fmt: skip
    """One NMPC team run on plant ``kind``; returns ``(result, MuJoCoPlant or None)``."""
    from ..options import TeamOptions
    from ..scheduler import simulate

    N = x0.shape[0]
    pose_plant, mj = _pose_plant(p, kind, N, float(p["T"]))
    plant = _TimedPlant(pose_plant)
    ctrl = team.pop("controller", None) or _controller(p, radius, max(N - 1, 1), float(p.get("consistency", 0.0)))
    start, cpu = time.perf_counter(), time.process_time()
    topology = team.pop("topology", np.zeros((N, N)))
    res = simulate(ctrl, topology, x0, steps, TeamOptions(plant=plant, tol=float(p["tol"]), **team),
                   progress=p["progress"], label=label)  # fmt: skip
    res.meta["timing"] = _timing(res, time.perf_counter() - start, time.process_time() - cpu, plant)
    res.extras["v_command"] = res.u[:, :, 0]
    res.extras["omega_command"] = res.u[:, :, 1]
    return res, mj


def _chained_run(p: Mapping[str, Any], kind: str, agent: Any, proto: Any, x0: np.ndarray, steps: int,
                 leader: Any, topology: np.ndarray, pinning: np.ndarray, label: str,
                 lateral: np.ndarray | None = None) -> tuple[Any, Any]:  # fmt: skip
    """One run of chained-form fixed-time agents on plant ``kind`` (through :class:`ChainedPosePlant`)."""
    from ..options import TeamOptions
    from ..plants.mujoco import ChainedPosePlant
    from ..scheduler import simulate
    from ..strategies import ExchangeRounds

    N = x0.shape[0]
    pose_plant, mj = _pose_plant(p, kind, N, float(p["T"]))
    timed = _TimedPlant(pose_plant)
    plant = ChainedPosePlant(timed, v_max=proto.v_max, lateral_offsets=lateral, omega=p["omega_feedback"])
    rounds = int(getattr(proto, "exchange_rounds", 1))
    # As the fixed-time engine runs them: a diverging digital law is a result (the robot leaves the team).
    start, cpu = time.perf_counter(), time.process_time()
    options = TeamOptions(leader=leader, pinning=pinning, leader_preview=False, weighted=True, plant=plant,
                          on_nonfinite="exclude", fallback_warning=1.0, tol=float(p["tol"]))  # fmt: skip
    res = simulate(agent, topology, x0, steps, options, progress=False, label=label, strategy=ExchangeRounds(rounds))
    res.meta["timing"] = _timing(res, time.perf_counter() - start, time.process_time() - cpu, timed)
    from ..fixedtime.chained import chained_to_pose

    pose, omega = chained_to_pose(np.nan_to_num(res.x))
    with np.errstate(all="ignore"):
        v = res.u[..., 1] + res.x[:-1, :, 2] * res.x[:-1, :, 1]
    res.extras.update(pose=pose, leader_pose=chained_to_pose(np.nan_to_num(res.leader))[0], omega=omega,
                      v_command=v if proto.v_max is None else np.clip(v, -proto.v_max, proto.v_max),
                      omega_command=omega[:-1] + 0.5 * float(p["T"]) * res.u[..., 0])  # fmt: skip
    res.meta["rounds"] = rounds
    return res, mj


def _bounded_run(p: Mapping[str, Any], kind: str, agent: Any, proto: Any, x0: np.ndarray, steps: int,
                 leader: Any, topology: np.ndarray, pinning: np.ndarray, label: str) -> tuple[Any, Any]:  # fmt: skip
    """One run of bounded fixed-time agents (state pose and speeds) on plant ``kind`` (through :class:`TwistPlant`)."""
    from ..options import TeamOptions
    from ..plants.twist import TwistPlant
    from ..scheduler import simulate
    from ..strategies import ExchangeRounds

    N = x0.shape[0]
    pose_plant, mj = _pose_plant(p, kind, N, float(p["T"]))
    timed = _TimedPlant(pose_plant)
    plant = TwistPlant(timed, v_max=float(p["v_max"]), omega_max=float(p["omega_max"]))
    rounds = int(getattr(proto, "exchange_rounds", 1))
    start, cpu = time.perf_counter(), time.process_time()
    options = TeamOptions(leader=leader, pinning=pinning, leader_preview=False, weighted=True, plant=plant,
                          on_nonfinite="exclude", fallback_warning=1.0, tol=float(p["tol"]))  # fmt: skip
    res = simulate(agent, topology, x0, steps, options, progress=False, label=label, strategy=ExchangeRounds(rounds))
    res.meta["timing"] = _timing(res, time.perf_counter() - start, time.process_time() - cpu, timed)
    res.extras.update(pose=res.x[..., :3].copy(), leader_pose=res.leader[:, :3].copy(), omega=res.x[..., 4].copy(),
                      v_command=res.u[..., 0].copy(), omega_command=res.u[..., 1].copy())  # fmt: skip
    res.meta.update(rounds=rounds, plant_clipped_commands=plant.clipped)
    return res, mj


def _bounded_bound(proto: Any, x0: np.ndarray, refs0: np.ndarray, leader: np.ndarray, T: float) -> dict[str, Any]:
    """Return the settling bound of a bounded run (the law's, with ``T_o`` for a protocol) and its reference class."""
    cls = proto.reference_class(leader)
    bounds = proto.bound_for(x0, refs0, cls["v_ref"], T)
    msgs = proto.law.assumptions(cls["v_ref"], cls["kappa"])
    if not cls["constant_curvature"]:
        msgs.append("the reference's curvature changes along the run: the bound is that of its initial curvature "
                    "and holds while the reference keeps it")  # fmt: skip
    return {"settling_bound": float(np.max(bounds)), "settling_bound_per_agent": bounds.tolist(),
            "reference_class": {**cls, "v_ref": list(cls["v_ref"])}, "assumption_messages": msgs}  # fmt: skip


def _lateral(pose: np.ndarray, lateral: np.ndarray | None) -> np.ndarray:
    """Positions (K, N, 2) of robots ``lateral`` m left of the poses (K, N, 3) (or (K, 3) broadcast to N)."""
    if lateral is None:
        return pose[..., :2]
    if pose.ndim == 2:
        pose = np.repeat(pose[:, None, :], lateral.size, axis=1)
    return pose[..., :2] + lateral[None, :, None] * _normals(pose[..., 2])


def _chained_extras(res: Any, lateral: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Robot poses (K, N, 3) of the kinematic run and the targets (K, N, 2) of chained agents."""
    pose = res.extras["pose"]
    robot = pose.copy()
    robot[..., :2] = _lateral(pose, lateral)
    target = _lateral(res.extras["leader_pose"], lateral if lateral is not None else np.zeros(res.N))
    return robot, target


@contextmanager
def _gain_warnings(into: list[str]) -> Iterator[None]:
    """Record the fixed-time gain-condition warnings into ``into`` (they go to the result's metadata)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GainConditionWarning)
        yield
    into.extend(str(w.message) for w in caught if issubclass(w.category, GainConditionWarning))


# ----------------------------------------------------------------------------- figures
def _axes_paths(ax: Any, results: Mapping[str, Any], controller: str) -> None:
    styles = {"kinematic": dict(ls="-", lw=1.4), "mujoco": dict(ls="--", lw=1.4)}
    mine = {label: r for label, r in results.items() if label.rsplit("-", 1)[0] == controller}
    for r in mine.values():
        kind = r.meta["plant_name"]
        pose = r.extras["robot_pose"]
        for i in range(pose.shape[1]):
            ax.plot(pose[:, i, 0], pose[:, i, 1], color=f"C{i}", label=f"robot {i + 1}, {kind}", **styles[kind])
            ax.plot(pose[0, i, 0], pose[0, i, 1], "o", color=f"C{i}", ms=4)
    first = next(iter(mine.values()))
    target = first.extras["target"]
    for i in range(target.shape[1]):
        ax.plot(target[:, i, 0], target[:, i, 1], ":", color="k", lw=1, label="target" if i == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{controller}: kinematic (solid) and MuJoCo (dashed)")
    ax.legend(fontsize=7)


def _controllers(results: Mapping[str, Any]) -> list[str]:
    seen: list[str] = []
    for label in results:
        ctrl = label.rsplit("-", 1)[0]
        if ctrl not in seen:
            seen.append(ctrl)
    return seen


def _figures_common(results: Mapping[str, Any], name: str, error_label: str) -> dict[str, Any]:
    """Paths per controller, the position error over time, and the wheel torques and slip in MuJoCo."""
    from matplotlib.figure import Figure

    figs: dict[str, Any] = {}
    ctrls = _controllers(results)
    fig = Figure(figsize=(5.5 * len(ctrls), 5.0), constrained_layout=True)
    for ax, ctrl in zip(np.atleast_1d(fig.subplots(1, len(ctrls))), ctrls, strict=True):
        _axes_paths(ax, results, ctrl)
    figs[f"{name}_paths"] = fig
    fig = Figure(figsize=(8, 4), constrained_layout=True)
    ax = fig.subplots()
    for k, (label, r) in enumerate(results.items()):
        ax.plot(r.t, r.extras["position_error"], color=f"C{k // 2}", ls="-" if k % 2 == 0 else "--", lw=1.2,
                label=label)  # fmt: skip
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(error_label)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3, which="both")
    figs[f"{name}_error"] = fig
    physical = {label: r for label, r in results.items() if "wheel_torque_peak" in r.extras}
    if physical:
        fig = Figure(figsize=(9, 6), constrained_layout=True)
        a_tau, a_slip = fig.subplots(2, 1, sharex=True)
        limit = None
        for k, (label, r) in enumerate(physical.items()):
            tau = np.max(r.extras["wheel_torque_peak"], axis=(1, 2))
            a_tau.step(r.t[:-1], tau, where="post", color=f"C{k}", lw=1, label=label)
            a_slip.step(r.t[:-1], np.max(r.extras["wheel_slip"], axis=(1, 2)), where="post", color=f"C{k}", lw=1,
                        label=f"{label}: longitudinal")  # fmt: skip
            a_slip.step(r.t[:-1], np.max(r.extras["lateral_slip"], axis=1), where="post", color=f"C{k}", lw=1,
                        ls=":", label=f"{label}: lateral")  # fmt: skip
            limit = r.meta["physics"]["wheel_torque_limit_Nm"]
        if limit:
            a_tau.axhline(limit, color="tab:red", ls="--", lw=1, label=f"torque limit {limit:.2f} N m")
        a_tau.set_ylabel("peak wheel torque per step (N m)")
        a_slip.set_ylabel("peak slip speed per step (m/s)")
        a_slip.set_yscale("symlog", linthresh=1e-3)
        a_slip.set_xlabel("t (s)")
        a_tau.legend(fontsize=7)
        a_slip.legend(fontsize=7, ncol=2)
        figs[f"{name}_wheels"] = fig
    return figs


def figure_comparison(results: Mapping[str, Any], title: str) -> Any:
    """Bars of every run's settling time (with the fixed-time bound), peak commands, input energy and band.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        A physics scenario's runs (each with ``meta["comparison"]``).
    title : str
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        Colour: the controller; hatched: the MuJoCo run.
    """
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    runs = next(iter(results.values())).meta["comparison"]["runs"]
    labels = list(results)
    ctrls = _controllers(results)
    x = np.arange(len(labels))
    colors = [f"C{ctrls.index(lab.rsplit('-', 1)[0]) % 10}" for lab in labels]
    hatches = ["//" if runs[lab]["plant"] == "mujoco" else "" for lab in labels]
    fig = Figure(figsize=(max(10.0, 1.1 * len(labels) + 5), 8.0), constrained_layout=True)
    axes = fig.subplots(2, 2).ravel()

    def values(key: str) -> np.ndarray:
        return np.array([runs[lab].get(key, np.nan) for lab in labels], dtype=float)

    def bars(ax: Any, vals: np.ndarray, offset: float = 0.0, width: float = 0.7, alpha: float = 1.0) -> None:
        for i in range(len(labels)):
            ax.bar(x[i] + offset, vals[i] if np.isfinite(vals[i]) else 0.0, width, color=colors[i], alpha=alpha,
                   hatch=hatches[i], edgecolor="k")  # fmt: skip
            if not np.isfinite(vals[i]):
                ax.text(x[i] + offset, 0.0, " never", ha="center", va="bottom", fontsize=8, rotation=90)

    a_set, a_peak, a_energy, a_band = axes
    bars(a_set, values("settling_time_s"))
    bound = values("settling_bound")
    if np.any(np.isfinite(bound)):
        a_set.plot(x[np.isfinite(bound)], bound[np.isfinite(bound)], "kv", ms=7, label="fixed-time settling bound")
    a_set.set_ylabel("settling time to 0.05 m (s)")
    bars(a_peak, values("peak_abs_v"), -0.2, 0.38)
    bars(a_peak, values("peak_abs_omega"), 0.2, 0.38, alpha=0.45)
    a_peak.axhline(0.8, color="tab:red", ls="--", lw=1, label="|v| limit 0.8 m/s (left bars)")
    a_peak.axhline(2.0, color="tab:purple", ls=":", lw=1, label="|omega| limit 2 rad/s (right bars, light)")
    a_peak.set_ylabel("peak commanded |v| (m/s) and |omega| (rad/s)")
    bars(a_energy, values("input_energy"))
    a_energy.set_ylabel("input energy T sum (v^2 + omega^2) (m^2/s, rad^2/s)")
    bars(a_band, np.maximum(values("band_m"), 1e-16))
    a_band.set_yscale("log")
    a_band.set_ylabel("largest position error over the last 5 s (m)")
    proxies = [Patch(facecolor=f"C{k % 10}", edgecolor="k", label=c) for k, c in enumerate(ctrls)]
    proxies += [Patch(facecolor="white", edgecolor="k", label="kinematic"),
                Patch(facecolor="white", edgecolor="k", hatch="//", label="MuJoCo")]  # fmt: skip
    for ax in axes:
        ax.set_xticks(x)
        ax.set_xticklabels(labels, rotation=30, ha="right", fontsize=8)
        ax.grid(True, axis="y", alpha=0.3)
        handles, _names = ax.get_legend_handles_labels()
        ax.legend(handles=proxies + handles, fontsize=7)
    fig.suptitle(title)
    return fig


def figures_track(results: Mapping[str, Any]) -> dict[str, Any]:
    """Paths, position error, the comparison bars and, in MuJoCo, wheel torques and slip of ``physics-track``."""
    figs = _figures_common(results, "physics_track", "position error (m)")
    figs["physics_track_comparison"] = figure_comparison(results, "physics-track: NMPC and fixed-time, kinematic "
                                                         "and MuJoCo")  # fmt: skip
    return figs


def figures_leader_follower(results: Mapping[str, Any]) -> dict[str, Any]:
    """Paths, formation error, the comparison bars and, in MuJoCo, wheel torques and slip of the 5.4.2 team."""
    figs = _figures_common(results, "physics_leader_follower", "largest formation error (m)")
    figs["physics_leader_follower_comparison"] = figure_comparison(
        results, "physics-leader-follower: NMPC and fixed-time, kinematic and MuJoCo"
    )
    return figs


def figures_swap(results: Mapping[str, Any]) -> dict[str, Any]:
    """Paths of every run, the smallest distance over time, and the MuJoCo contacts between robots."""
    from matplotlib.figure import Figure

    figs: dict[str, Any] = {}
    n = len(results)
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(5.0 * cols, 5.0 * rows), constrained_layout=True)
    axes = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    for ax, (label, r) in zip(axes, results.items()):
        pose = r.extras["robot_pose"]
        for i in range(pose.shape[1]):
            ax.plot(pose[:, i, 0], pose[:, i, 1], color=f"C{i}", lw=1.2)
            ax.plot(pose[0, i, 0], pose[0, i, 1], "o", color=f"C{i}", ms=4)
            ax.plot(r.extras["target"][-1, i, 0], r.extras["target"][-1, i, 1], "x", color=f"C{i}", ms=6)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        contacts = (r.meta.get("physics") or {}).get("contact_pairs")
        extra = f", {len(contacts)} pairs in contact" if contacts is not None else \
            f", {len(r.meta.get('footprint_overlap_pairs', []))} footprint overlaps"  # fmt: skip
        ax.set_title(f"{label}{extra}", fontsize=9)
    for ax in axes[n:]:
        ax.set_visible(False)
    figs["physics_swap_paths"] = fig
    fig = Figure(figsize=(8, 6), constrained_layout=True)
    a_d, a_c = fig.subplots(2, 1, sharex=True)
    for k, (label, r) in enumerate(results.items()):
        pos = r.extras["robot_pose"][:, :, :2]
        d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=3)
        d[:, np.arange(r.N), np.arange(r.N)] = np.inf
        a_d.plot(r.t, d.min(axis=(1, 2)), color=f"C{k // 2}", ls="-" if k % 2 == 0 else "--", lw=1.2, label=label)
        if "robot_contacts" in r.extras:
            steps = np.triu(r.extras["robot_contacts"], 1).sum(axis=(1, 2))
            a_c.step(r.t[:-1], steps, where="post", color=f"C{k // 2}", lw=1.2, label=label)
    d_safe = float(next(iter(results.values())).meta["d_safe"])
    a_d.axhline(d_safe, color="tab:red", ls="--", lw=1, label=f"d_safe = {d_safe:g} m")
    a_d.set_ylabel("smallest distance between robots (m)")
    a_d.set_ylim(bottom=0.0)
    a_d.legend(fontsize=7)
    a_c.set_ylabel("robot-robot contact (pair x physics steps per sample)")
    a_c.set_xlabel("t (s)")
    a_c.legend(fontsize=7)
    figs["physics_swap_distances"] = fig
    return figs


# ----------------------------------------------------------------------------- physics-track
#: Controllers of ``physics-track``: the NMPC solved by IPOPT, the NMPC's real-time iteration, the bounded fixed-time
#: tracker and (optional) the thesis's tracker (2.54).
TRACK_CONTROLLERS = ("nmpc", "nmpc-rti", "fixed-time", "fixed-time-thesis")


def _track_nmpc(p: Mapping[str, Any], method: str) -> Any:
    """Return the tracking NMPC of ``physics-track`` (one robot, no avoidance) solved by ``method`` (ipopt, rti)."""
    from ..controllers.nmpc import UnicycleNMPC

    if method == "ipopt":
        return _controller(p, None, 1)
    return UnicycleNMPC(T=p["T"], Hp=p["Hp"], v_bounds=p["v_max"], omega_bounds=p["omega_max"], dv_bounds=p["dv_max"],
                        domega_bounds=p["domega_max"], shooting=p["shooting"], collision_radius=None, max_neighbors=1,
                        method=method)  # fmt: skip


@register(
    "physics-track",
    "One Minilab on the 5.4.1 line-plus-circle path, NMPC (IPOPT, RTI) and fixed-time tracker, kinematic vs MuJoCo",
    params=[
        Param("t_final", "float", 20.0, "duration, s"),
        *_nmpc_params(),
        *LINE_CIRCLE_PARAMS,
        Param(
            "controllers",
            "choices",
            list(TRACK_CONTROLLERS[:3]),
            "which controllers: NMPC with IPOPT, NMPC with the real-time iteration, bounded fixed-time tracker, "
            "the thesis's tracker (2.54)",
            choices=TRACK_CONTROLLERS,
        ),
        *_physics_params(),
    ],
    figures=figures_track,
    reference="thesis section 5.4.1 (Figs. 5.13-5.15) against MuJoCo physics",
)
def run_track(**p: Any) -> dict[str, Any]:
    """Track the 5.4.1 path with the NMPC (IPOPT, RTI) and the fixed-time tracker, kinematic and in MuJoCo.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show physics-track``).

    Returns
    -------
    dict of str to SimulationResult
        ``"nmpc-kinematic"``, ``"nmpc-mujoco"``, ``"nmpc-rti-kinematic"``, ``"nmpc-rti-mujoco"``
        (UnicycleResult: ``x`` the poses the controller received), ``"fixed-time-kinematic"``, ``"fixed-time-mujoco"``
        (FixedTimeResult: ``x`` poses and speeds, ``meta["settling_bound"]``), ``"fixed-time-thesis-*"``
        (FixedTimeResult: ``x`` chained states); see the module docstring for the extras.
    """
    from ..fixedtime.agents import BoundedTrackingAgent, UnicycleTrackingAgent
    from ..fixedtime.bounded import BoundedUnicycleTracking
    from ..fixedtime.chained import pose_to_chained
    from ..fixedtime.unicycle import UnicycleTracking
    from ..plants.ode import SampledODE
    from .fixedtime_unicycle import reference_line_circle

    t_final, T = float(p["t_final"]), float(p["T"])
    steps = round(t_final / T)
    pose0 = np.asarray(p["pose0"], dtype=float)
    ref = line_circle_pose(t_final, p["v_ref"], p["radius"], p["t_line"])
    out: dict[str, Any] = {}
    for controller in p["controllers"]:
        for kind in p["plants"]:
            label = _label(controller, kind)
            if controller in ("nmpc", "nmpc-rti"):
                method = "rti" if controller == "nmpc-rti" else "ipopt"
                res, mj = _nmpc_run(p, kind, pose0[None, :], steps, label, radius=None,
                                    controller=_track_nmpc(p, method), topology=np.zeros((1, 1)), leader=ref,
                                    pinning=[1.0])  # fmt: skip
                target = res.leader_output[:, None, :]
                _finish(res, kind, mj, res.x, target, model=_model(p), scenario="physics-track",
                        controller_name=controller, method=method)  # fmt: skip
            elif controller == "fixed-time":
                msgs: list[str] = []
                with _gain_warnings(msgs):
                    proto = BoundedUnicycleTracking(v_max=float(p["v_max"]), omega_max=float(p["omega_max"]),
                                                    accel_max=float(p["dv_max"]) / T,
                                                    alpha_max=float(p["domega_max"]) / T)  # fmt: skip
                    agent = BoundedTrackingAgent(proto, T, "implicit")
                    ref_state = line_circle_state(t_final, p["v_ref"], p["radius"], p["t_line"])
                    x0 = np.concatenate([pose0, [0.0, 0.0]])[None, :]
                    res, mj = _bounded_run(p, kind, agent, proto, x0, steps, ref_state, np.zeros((1, 1)), np.ones(1),
                                           label)  # fmt: skip
                res.meta.update(_bounded_bound(proto, x0, ref_state(0.0)[None, :], res.leader, T))
                _finish(res, kind, mj, res.extras["pose"], res.extras["leader_pose"][:, None, :2], model=_model(p),
                        scenario="physics-track", controller_name="fixed-time", warnings=msgs,
                        law="bounded path-frame tracker, consistent discretisation, 10 Hz, |v| <= v_max, "
                        "|omega| <= omega_max, |domega| <= domega_max per step, speed increases <= dv_max per "
                        "step (the NMPC's rate bounds; the turn-rate cap and the mode switches may lower v "
                        "faster)")  # fmt: skip
            else:
                xd0, ud = reference_line_circle(t_final, p["v_ref"], p["radius"], p["t_line"])
                msgs = []
                with _gain_warnings(msgs):
                    proto = UnicycleTracking(20.0, 20.0, 10.0, 10.0, d_max=(1.0, 1.0), v_max=float(p["v_max"]))
                    agent = UnicycleTrackingAgent(proto, T, "implicit", leader_input=ud)

                    def field(t: float, z: np.ndarray, proto: Any = proto, ud: Any = ud) -> np.ndarray:
                        return proto.leader_rhs(t, z, np.asarray(ud(t), dtype=float))

                    leader = SampledODE(field, xd0, T, T / 20)
                    res, mj = _chained_run(p, kind, agent, proto, pose_to_chained(pose0, 0.0)[None, :], steps, leader,
                                           np.zeros((1, 1)), np.ones(1), label)  # fmt: skip
                robot, target = _chained_extras(res, None)
                _finish(res, kind, mj, robot, target, model=_model(p), scenario="physics-track",
                        controller_name="fixed-time-thesis",
                        warnings=msgs, law="tracker (2.54)-(2.56), implicit, 10 Hz, |v| <= v_max")  # fmt: skip
            res.meta["reference"] = {k: p[k] for k in ("v_ref", "radius", "t_line")}
            out[label] = res
    return _annotate(out, float(p["tol"]))


# ----------------------------------------------------------------------------- physics-leader-follower
def leader_circle(v: float, omega: float) -> Any:
    """Return the leader's pose ``t -> (x, y, theta)`` on the circle of 5.4.2 from the origin, heading 0.

    ``x = (v / omega) sin(omega t)``, ``y = (v / omega) (1 - cos(omega t))``, ``theta = omega t``.
    """
    R = v / omega

    def pose(t: float) -> np.ndarray:
        return np.array([R * np.sin(omega * t), R * (1 - np.cos(omega * t)), omega * t])

    return pose


def _lf_graph() -> tuple[np.ndarray, np.ndarray]:
    """Followers hear each other; follower 1 hears the leader (a spanning tree from the leader)."""
    return np.array([[0.0, 1.0], [1.0, 0.0]]), np.array([1.0, 0.0])


@register(
    "physics-leader-follower",
    "The 5.4.2 team (leader v = 0.2 m/s, omega = 0.8 rad/s, two followers), NMPC and fixed-time consensus, "
    "kinematic vs MuJoCo",
    params=[
        Param("t_final", "float", 25.0, "duration, s"),
        *_nmpc_params(),
        Param("v_leader", "float", 0.2, "leader speed, m/s"),
        Param("omega_leader", "float", 0.8, "leader turn rate, rad/s"),
        Param("x0", "array", LF_X0, "follower start poses (2, 3): x, y in m, theta in rad"),
        Param("offsets", "array", LF_OFFSETS, "NMPC formation offsets from the leader, world frame (2, 2), m"),
        Param("lateral_offsets", "array", LF_LATERAL_OFFSETS, "consensus: lateral offsets, leader body frame (2,), m"),
        Param("d_min", "float", 0.6, "NMPC: minimum distance between the followers, m"),
        Param("observer_eps", "float", 10.0, "bounded consensus: observer parameter eps of gains (2.68), 1/s"),
        Param(
            "controllers",
            "choices",
            ["nmpc", "fixed-time"],
            "which controllers: NMPC formation, bounded fixed-time consensus, the thesis's chained consensus protocol",
            choices=("nmpc", "fixed-time", "fixed-time-thesis"),
        ),
        *_physics_params(),
    ],
    figures=figures_leader_follower,
    reference="thesis section 5.4.2 against MuJoCo physics",
)
def run_leader_follower(**p: Any) -> dict[str, Any]:
    """Run the 5.4.2 leader-follower team, NMPC formation and fixed-time consensus, kinematic and in MuJoCo.

    The leader is virtual (a reference every pinned follower receives); the
    followers hear each other and follower 1 hears the leader.  The consensus
    protocol uses the 2.6.2 gains (``alpha1 = beta1 = 5.12``, ``alpha2 = beta2 = 2.56``,
    ``a = 0.3``, ``b = 0.8``, ``rho = (10, 10.1, 10, 10.5)``, ``sigma = 24``), the
    leader-input bound ``u0_max = (0, v)`` (``u2 = v cos(omega t)`` on the
    circle), ``|v| <= v_max`` and ``final_law="sliding"``.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show physics-leader-follower``).

    Returns
    -------
    dict of str to SimulationResult
        ``"nmpc-kinematic"``, ``"nmpc-mujoco"``, ``"fixed-time-kinematic"``, ``"fixed-time-mujoco"``.
    """
    from ..fixedtime.agents import BoundedConsensusAgent, UnicycleConsensusAgent
    from ..fixedtime.bounded import BoundedUnicycleProtocol
    from ..fixedtime.chained import pose_to_chained
    from ..fixedtime.network import LeaderFollowerNetwork
    from ..fixedtime.unicycle import UnicycleProtocol

    t_final, T = float(p["t_final"]), float(p["T"])
    steps = round(t_final / T)
    v, w = float(p["v_leader"]), float(p["omega_leader"])
    if w == 0:
        raise ParameterError("omega_leader must not be 0 (the consensus protocol needs x_20 != 0, Assumption 9)")
    x0 = np.asarray(p["x0"], dtype=float).reshape(-1, 3)
    offsets = np.asarray(p["offsets"], dtype=float).reshape(x0.shape[0], 2)
    lateral = np.asarray(p["lateral_offsets"], dtype=float).reshape(x0.shape[0])
    adj, pin = _lf_graph()
    leader = leader_circle(v, w)
    out: dict[str, Any] = {}
    for controller in p["controllers"]:
        for kind in p["plants"]:
            label = _label(controller, kind)
            if controller == "nmpc":
                res, mj = _nmpc_run(p, kind, x0, steps, label, radius=float(p["d_min"]), topology=adj, leader=leader,
                                    pinning=pin, offsets=offsets)  # fmt: skip
                target = res.leader_output[:, None, :] + offsets[None]
                _finish(res, kind, mj, res.x, target, model=_model(p), scenario="physics-leader-follower",
                        controller_name="nmpc",
                        leader_description=f"circle, v = {v} m/s, omega = {w} rad/s",
                        d_min=float(p["d_min"]))  # fmt: skip
            elif controller == "fixed-time":
                msgs = []
                with _gain_warnings(msgs):
                    proto = BoundedUnicycleProtocol(LeaderFollowerNetwork(adj, pin), eps=float(p["observer_eps"]),
                                                    offsets=offsets, v_max=float(p["v_max"]),
                                                    omega_max=float(p["omega_max"]),
                                                    accel_max=float(p["dv_max"]) / T,
                                                    alpha_max=float(p["domega_max"]) / T)  # fmt: skip
                    agent = BoundedConsensusAgent(proto, T, "implicit")

                    def leader_state(t: float, leader: Any = leader) -> np.ndarray:
                        return np.concatenate([leader(t), [v, w]])

                    xs0 = np.column_stack([x0, np.zeros((x0.shape[0], 2))])
                    res, mj = _bounded_run(p, kind, agent, proto, xs0, steps, leader_state, adj, pin, label)
                res.extras["reference_offset"] = proto.reference_offset()  # the formation: errors to leader + offset
                k_o = min(int(np.ceil(proto.observer_time / T - 1e-9)), res.t.size - 1)
                res.meta.update(_bounded_bound(proto, xs0, proto.references(np.tile(res.leader[k_o], (x0.shape[0], 1))),
                                               res.leader, T))  # fmt: skip
                target = res.leader[:, None, :2] + offsets[None]
                _finish(res, kind, mj, res.extras["pose"], target, model=_model(p), scenario="physics-leader-follower",
                        controller_name="fixed-time", warnings=msgs, offsets=offsets.tolist(),
                        law="bounded path-frame consensus: observer (2.66) on (x, y, theta, v, omega), 30 exchange "
                        "rounds, consistent discretisation, 10 Hz, |v| <= v_max, |omega| <= omega_max, "
                        "|domega| <= domega_max per step, speed increases <= dv_max per step (the NMPC's rate "
                        "bounds; the turn-rate cap and the mode switches may lower v faster)",
                        observer_time=proto.observer_time,
                        leader_description=f"circle, v = {v} m/s, omega = {w} rad/s")  # fmt: skip
            else:
                msgs = []
                with _gain_warnings(msgs):
                    proto = UnicycleProtocol(LeaderFollowerNetwork(adj, pin), 5.12, 5.12, 2.56, 2.56, a=0.3, b=0.8,
                                             u0_max=(0.0, abs(v)), d_max=(0.2, 0.3), rho=(10.0, 10.1, 10.0, 10.5),
                                             sigma=24.0, v_max=float(p["v_max"]), final_law="sliding")  # fmt: skip
                    agent = UnicycleConsensusAgent(proto, T, "implicit")

                    def chained_leader(t: float, leader: Any = leader) -> np.ndarray:
                        return pose_to_chained(leader(t), w)

                    # the virtual chained points sit lateral_offsets to the right of the robots (z = virtual point)
                    virtual = x0.copy()
                    virtual[:, :2] -= lateral[:, None] * _normals(x0[:, 2])
                    res, mj = _chained_run(p, kind, agent, proto, pose_to_chained(virtual, 0.0), steps, chained_leader,
                                           adj, pin, label, lateral)  # fmt: skip
                robot, target = _chained_extras(res, lateral)
                _finish(res, kind, mj, robot, target, model=_model(p), scenario="physics-leader-follower",
                        controller_name="fixed-time-thesis", warnings=msgs, lateral_offsets=lateral.tolist(),
                        law="consensus (2.66), (2.83)-(2.86), implicit, 10 Hz, |v| <= v_max, final_law sliding",
                        leader_description=f"circle, v = {v} m/s, omega = {w} rad/s")  # fmt: skip
            out[label] = res
    return _annotate(out, float(p["tol"]))


# ----------------------------------------------------------------------------- physics-swap
def footprint_overlaps(poses: np.ndarray, params: Any = None) -> np.ndarray:
    """Which pairs of Minilab footprints overlap, per sample (separating axes of the chassis rectangles).

    Parameters
    ----------
    poses : numpy.ndarray, shape (K, N, 3)
        Axle-midpoint poses ``(x, y, theta)``.
    params : MinilabParams, optional
        Body length and width and the chassis offset behind the axle (defaults).

    Returns
    -------
    numpy.ndarray, shape (K, N, N), bool
        ``True`` where the rectangles of robots ``i`` and ``j`` intersect (symmetric, false diagonal).
    """
    from ..plants.minilab import MinilabParams

    par = params or MinilabParams()
    pose = np.asarray(poses, dtype=float)
    K, N, _ = pose.shape
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    centre = pose[..., :2] - par.com_offset * np.stack([c, s], axis=-1)
    axes = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], axis=-2)  # (K, N, 2 axes, 2)
    half = np.array([par.length / 2, par.width / 2])
    corners = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]]) * half  # (4, 2) in the body frame
    pts = centre[:, :, None, :] + np.einsum("cj,knjd->kncd", corners, axes)  # (K, N, 4, 2)
    out = np.zeros((K, N, N), dtype=bool)
    for i in range(N):
        for j in range(i + 1, N):
            separated = np.zeros(K, dtype=bool)
            for owner in (i, j):
                for a in range(2):
                    ax = axes[:, owner, a, :]  # (K, 2)
                    pi = np.einsum("kcd,kd->kc", pts[:, i], ax)
                    pj = np.einsum("kcd,kd->kc", pts[:, j], ax)
                    separated |= (pi.max(axis=1) < pj.min(axis=1)) | (pj.max(axis=1) < pi.min(axis=1))
            out[:, i, j] = out[:, j, i] = ~separated
    return out


@register(
    "physics-swap",
    "Six Minilabs swap places across a 2 m circle with and without NMPC avoidance, kinematic vs MuJoCo contacts",
    params=[
        *SWAP_PARAMS,
        Param("tol", "float", 0.05, "settling tolerance on the goal error, m"),
        Param(
            "variants", "choices", ["avoidance", "no-avoidance"], "which runs", choices=("avoidance", "no-avoidance")
        ),
        Param("progress", "bool", None, "progress bar (default: on a terminal)", optional=True),
        *_physics_params(),
    ],
    figures=figures_swap,
    reference="SPEC section 7 swap (unicycle-swap) against MuJoCo contacts",
)
def run_swap_physics(**p: Any) -> dict[str, Any]:
    """Run the six-robot swap with and without avoidance, on the kinematic plant and in MuJoCo.

    Parameters
    ----------
    **p
        The declared parameters (``dmpc show physics-swap``); the NMPC settings are
        those of ``unicycle-swap``.

    Returns
    -------
    dict of str to UnicycleResult
        ``"avoidance-kinematic"``, ``"avoidance-mujoco"``, ``"no-avoidance-kinematic"``,
        ``"no-avoidance-mujoco"``.  ``meta["physics"]["contact_pairs"]`` lists the
        pairs MuJoCo found in contact, ``meta["footprint_overlap_pairs"]`` the pairs
        whose chassis rectangles overlapped at some sample (the only "contact" a
        kinematic run can have), ``meta["collisions"]`` the pairs closer than ``d_safe``.
    """
    x0, goals = swap_start(6, float(p["radius"]))
    N = x0.shape[0]
    out: dict[str, Any] = {}
    for variant in p["variants"]:
        avoid = variant == "avoidance"
        for kind in p["plants"]:
            label = _label(variant, kind)
            ctrl = swap_controller(p, N, avoid)
            res, mj = _nmpc_run(p, kind, x0, int(p["steps"]), label, radius=None, controller=ctrl,
                                leader=np.zeros(2), pinning=np.ones(N), offsets=goals)  # fmt: skip
            target = np.broadcast_to(goals, (res.t.size, N, 2))
            _finish(res, kind, mj, res.x, target, model=_model(p), scenario="physics-swap", variant=variant,
                    d_safe=float(p["d_safe"]),
                    radius=float(p["radius"]))  # fmt: skip
            pos = res.extras["robot_pose"]
            overlap = footprint_overlaps(pos, _model(p))
            res.meta.update(
                collisions=[list(c) for c in close_pairs(pos[:, :, :2], float(p["d_safe"]))],
                footprint_overlap_pairs=[[i, j] for i in range(N) for j in range(i + 1, N) if overlap[:, i, j].any()],
                final_goal_error_m=float(np.max(np.linalg.norm(pos[-1, :, :2] - goals, axis=1))),
            )  # fmt: skip
            out[label] = res
    return _annotate(out, float(p["tol"]))
