"""Plants at their edges: wrong calls, impossible starts (robots inside each other, beyond MuJoCo's range), a
physics world that diverges, steps that would never end; each a named error, never a silently wrong pose."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import dmpc
from dmpc import graphs, models
from dmpc.errors import DMPCError, NonFiniteError, ParameterError
from dmpc.plants import AgentPlants, LinearPlant, UnicyclePlant

from .wrong_inputs import WRONG, clean

mujoco = pytest.importorskip("mujoco")
from dmpc.plants.mujoco import MuJoCoPlant  # noqa: E402

FAST = settings(derandomize=True, deadline=None, max_examples=80, suppress_health_check=[HealthCheck.too_slow])


def _world(**kwargs) -> MuJoCoPlant:
    return MuJoCoPlant(2, settle=0.0, **kwargs)


@pytest.mark.parametrize(
    ("second", "overlap"),
    [
        ([0.0, 0.0, 0.0], True),  # the same place
        ([0.3, 0.0, 0.0], True),  # 0.3 m behind a 0.409 m long chassis
        ([0.0, 0.3, np.pi / 2], True),  # side by side, 0.3 m apart, 0.364 m wide
        ([1.0, 0.0, 0.0], False),
        ([0.0, 0.6, 0.0], False),
    ],
)
def test_robots_placed_inside_each_other_are_refused(second, overlap):
    plant = _world()
    x = [np.zeros(3), np.array(second)]
    if overlap:
        with pytest.raises(ParameterError, match="robots 0 and 1 overlap at their start poses"):
            plant.step(0.0, 0.1, x, [np.zeros(2), np.zeros(2)])
    else:
        out = plant.step(0.0, 0.1, x, [np.zeros(2), np.zeros(2)])
        assert np.allclose(out[1][:2], second[:2], atol=0.01)  # at rest where it was put


@pytest.mark.parametrize("pose", [[1e12, 0.0, 0.0], [0.0, -2e6, 0.0], [5.0, 0.0, 1e30]])
def test_starts_beyond_mujocos_range_are_refused_instead_of_silently_reset(pose):
    """MuJoCo resets the whole world on positions beyond 1e10 m (a silent teleport); such a start is refused."""
    with pytest.raises(ParameterError, match=r"robot 1 cannot be placed at .* within 1e\+06 m"):
        _world().step(0.0, 0.1, [np.zeros(3), np.array(pose)], [np.zeros(2), np.zeros(2)])


def test_a_diverging_world_is_a_named_error_with_the_robot(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT where it runs
    plant = _world()
    x = [np.zeros(3), np.array([2.0, 0.0, 0.0])]
    plant.step(0.0, 0.1, x, [np.zeros(2), np.zeros(2)])
    plant.data.qvel[plant._qvel_root[1]] = 1e12  # a velocity MuJoCo calls unstable (its limit is 1e10)
    with pytest.raises(NonFiniteError, match=r"the physics diverged in the step from t = 0\.1 s: .*robot 1") as err:
        plant.step(0.1, 0.1, x, [np.zeros(2), np.zeros(2)])
    assert err.value.agent == 1


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: MuJoCoPlant(10**30), "n_robots must be in 1..10000"),
        (lambda: MuJoCoPlant(1, settle=1e9), "settle = 1e.09 s would be"),
        (lambda: MuJoCoPlant(1, pose_noise=[0.1, 0.1]), r"pose_noise must be a scalar or \(3,\)"),
        (lambda: MuJoCoPlant(1, feedback=["truth"]), "feedback must be one of"),
        (lambda: MuJoCoPlant(1, seed=-1), "seed must be in >= 0"),
        (lambda: _world().step(0.0, 1e9, [np.zeros(3), np.ones(3)], [np.zeros(2)] * 2), "physics steps of"),
        # a period of minutes would run for minutes: refused, not a hang (the draw dt = 191 s took > 60 s)
        (lambda: _world().step(0.0, 191.0, [np.zeros(3), np.ones(3)], [np.zeros(2)] * 2), "physics steps of"),
        (lambda: _world().step(0.0, float("inf"), [np.zeros(3), np.ones(3)], [np.zeros(2)] * 2), "dt must be"),
        (lambda: _world().step(float("nan"), 0.1, [np.zeros(3), np.ones(3)], [np.zeros(2)] * 2), "t must be"),
        (lambda: _world().step(0.0, 0.1, [np.zeros(3)], [np.zeros(2)]), "this world holds 2 robots"),
        (lambda: _world().attach(42), "result must be a SimulationResult"),
    ],
)
def test_wrong_worlds_and_calls_are_named_errors(make, match):
    with pytest.raises(DMPCError, match=match) as err:
        make()
    assert isinstance(err.value, (ValueError, TypeError))


@settings(FAST)
@given(where=st.sampled_from(["x", "u", "x[1]", "u[1]", "t", "dt"]), value=WRONG)
def test_mujoco_steps_with_wrong_arguments(where, value):
    args = {"t": 0.0, "dt": 0.1, "x": [np.zeros(3), np.array([1.0, 0.0, 0.0])], "u": [np.zeros(2), np.zeros(2)]}
    if where.endswith("[1]"):
        args[where[0]] = [args[where[0]][0], value]
    else:
        args[where] = value
    plant = _PLANT
    plant._t = None  # each call starts a run (places the robots)
    out = clean(lambda: plant.step(**args))
    if isinstance(out, list):  # a valid draw: poses, finite, near where the robots were put
        assert len(out) == 2 and all(np.isfinite(p).all() for p in out)


_PLANT = MuJoCoPlant(2, settle=0.0)


@settings(FAST)
@given(plant=st.sampled_from(["linear", "unicycle"]), where=st.sampled_from(["x", "u", "dt"]), value=WRONG)
def test_agent_plant_steps_with_wrong_arguments(plant, where, value):
    p = LinearPlant(models.double_integrator(0.1)) if plant == "linear" else UnicyclePlant()
    args = {"t": 0.0, "dt": 0.1, "x": np.zeros(p.n), "u": np.zeros(p.m), where: value}
    clean(lambda: p.step(**args))


def test_a_mujoco_team_whose_world_diverges_stops_with_the_robot_named(tmp_path, monkeypatch):
    """In the loop the divergence is not a NaN to exclude: the world was reset, every pose after it is unknown."""
    monkeypatch.chdir(tmp_path)
    nmpc = pytest.importorskip("casadi") and dmpc.UnicycleNMPC(Hp=5)
    plant = MuJoCoPlant(2, settle=0.0)

    def kick(step, agent, decision):
        if step == 2 and agent.id == 0:
            plant.data.qvel[plant._qvel_root[0]] = 1e12

    with pytest.raises(NonFiniteError, match=r"the physics diverged .*robot 0"):
        dmpc.simulate(nmpc, graphs.complete(2), [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]], 5,
                      dmpc.TeamOptions(plant=plant, on_nonfinite="exclude"), hooks=[kick], progress=False)  # fmt: skip


def test_agent_plants_refuse_a_team_call_of_the_wrong_size():
    team = AgentPlants([LinearPlant(models.single_integrator(0.1))] * 2)
    with pytest.raises(dmpc.DimensionError, match=r"x must hold one vector per agent \(2\), got 3"):
        team.step(0.0, 0.1, [np.zeros(1)] * 3, [np.zeros(1)] * 3)
    with pytest.raises(dmpc.ParameterError, match="x must be a sequence of 2 vectors"):
        team.step(0.0, 0.1, 5.0, [np.zeros(1)] * 2)
