"""Networked faults: loss, bursts, delay, measurement and process noise, dropout, and the fault matrix.

Statistical checks compare sample statistics with their parameters inside
bounds set by the sample size (z = 4.5: binomial and normal-approximation
intervals), on seeded draws, so they are deterministic.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

import dmpc
from dmpc import graphs, models
from dmpc.errors import DimensionError, ParameterError
from dmpc.messages import LEADER, StateMessage
from dmpc.plants import LinearPlant, NoisyPlant
from dmpc.scenarios import fault_matrix as fm
from dmpc.scheduler import Scheduler, build_team

TOPO = graphs.periodic(graphs.thesis_ch3_switching())
X0 = [[50.0], [-35.0], [60.0], [-200.0]]
Z = 4.5


def _si(**kw):
    return dmpc.CondensedMPC(models.single_integrator(0.1), Hp=6, Hu=2, **kw)


def _within_binomial(successes: int, n: int, p: float) -> bool:
    return abs(successes / n - p) <= Z * math.sqrt(p * (1 - p) / n) + 1e-12


def _runs(flags: np.ndarray, value: bool) -> list[int]:
    """Lengths of the maximal runs of ``value`` in ``flags``, without the (censored) first and last runs."""
    runs, count, seen_other = [], 0, False
    for f in flags:
        if f == value:
            count += 1
        else:
            if count and seen_other:
                runs.append(count)
            count, seen_other = 0, True
    return runs


# ----------------------------------------------------------------------------- the defaults change nothing
class LegacyBus:
    """The in-process bus as it was before bursts, noise and statistics (independent loss, fixed delay)."""

    def __init__(self, loss, delay, seed):
        self.loss, self.delay, self.seed = loss, delay, seed
        self._latest, self._history, self._links = {}, {}, {}

    def publish(self, message):
        self._latest[message.agent] = message
        if message.agent != LEADER:
            self._history.setdefault(message.agent, {})[message.step] = message

    def collect(self, receiver, sources, step):
        out = {}
        for j in sources:
            if j == LEADER:
                if LEADER in self._latest:
                    out[j] = self._latest[LEADER]
                continue
            current = self._links.get((receiver, j))
            oldest = -1 if current is None else current.step
            found = current
            for s in range(step - self.delay, oldest, -1):
                msg = self._history.get(j, {}).get(s)
                if msg is None:
                    continue
                if np.random.default_rng([self.seed, msg.agent + 1, msg.step, receiver + 1]).random() >= self.loss:
                    self._links[(receiver, j)] = found = msg
                    break
            if found is not None:
                out[j] = found
        return out

    def stats(self, receiver):
        return {}

    def describe(self):
        return {"type": "LegacyBus"}


@pytest.mark.parametrize(("loss", "delay", "seed"), [(0.3, 2, 7), (0.5, 0, 1), (0.0, 3, 0), (0.1, 5, 11)])
def test_existing_parameters_are_bitwise_the_old_channel(loss, delay, seed):
    def run(bus):
        sched = Scheduler(build_team(_si(), TOPO, X0), bus)
        sched.run(120)
        return sched.record.arrays()

    old = run(LegacyBus(loss, delay, seed))
    new = run(dmpc.InProcessBus(dmpc.Channel(loss, delay, seed)))
    np.testing.assert_array_equal(old["x"], new["x"])
    np.testing.assert_array_equal(old["u"], new["u"])
    assert dmpc.Channel(loss, delay, seed).describe() == {"loss": loss, "delay": delay, "seed": seed}


def test_new_parameters_at_their_defaults_and_statistics_leave_the_ideal_loop_bitwise():
    ideal = dmpc.simulate(_si(), TOPO, X0, 80)
    channels = (dmpc.Channel(0.0, 0, 7), dmpc.Channel(stats=True),
                dmpc.Channel(0.0, 0, 3, burst_exit=0.5, burst_loss=0.2, noise=0.0))  # fmt: skip
    for channel in channels:
        res = dmpc.simulate(_si(), TOPO, X0, 80, channel=channel)
        np.testing.assert_array_equal(ideal.x, res.x)
        np.testing.assert_array_equal(ideal.u, res.u)
    lossy = dmpc.simulate(_si(), TOPO, X0, 80, channel=dmpc.Channel(0.3, 2, 5))
    counted = dmpc.simulate(_si(), TOPO, X0, 80, channel=dmpc.Channel(0.3, 2, 5, stats=True))
    np.testing.assert_array_equal(lossy.x, counted.x)  # recording the statistics changes nothing


def test_channel_parameters_are_checked_with_their_ranges():
    for kwargs, message in (
        ({"burst_enter": 1.5}, r"burst_enter must be in \[0, 1\]"),
        ({"burst_exit": 0.0}, r"burst_exit must be in \(0, 1\]"),
        ({"burst_loss": -0.1}, r"burst_loss must be in \[0, 1\]"),
        ({"noise": -1.0}, "noise must be a standard deviation >= 0"),
        ({"noise": [[1.0]]}, "noise must be a standard deviation >= 0"),
        ({"stats": "yes"}, "stats must be True or False"),
        ({"loss": 1.0}, r"loss must be in \[0, 1\)"),
    ):
        with pytest.raises(ParameterError, match=message):
            dmpc.Channel(**kwargs)
    ch = dmpc.Channel(0.1, 1, 2, burst_enter=0.05, burst_exit=0.25, burst_loss=0.9, noise=[0.1, 0.2], stats=True)
    assert ch.noise == (0.1, 0.2) and ch.mean_burst == 4.0 and ch.mean_gap == 20.0
    assert ch.stationary_bad == pytest.approx(1 / 6) and ch.mean_loss == pytest.approx(5 / 6 * 0.1 + 1 / 6 * 0.9)
    assert ch.describe()["noise"] == [0.1, 0.2] and ch.describe()["mean_loss"] == pytest.approx(ch.mean_loss)


# ----------------------------------------------------------------------------- loss and delay statistics
@pytest.mark.parametrize("loss", [0.1, 0.3, 0.5])
def test_delivery_rate_matches_one_minus_loss(loss):
    bus = dmpc.InProcessBus(dmpc.Channel(loss, 0, 13))
    links = [(j, i) for j in range(4) for i in range(4) if i != j]
    steps = 2000
    delivered = sum(bus.arrives(j, i, k) for j, i in links for k in range(steps))
    assert _within_binomial(delivered, len(links) * steps, 1 - loss)
    # The same through the loop: on the complete graph with no delay each neighbour-step is one draw.
    res = dmpc.simulate(_si(), graphs.complete(4), X0, 250, channel=dmpc.Channel(loss, 0, 21, stats=True))
    fresh = res.extras["fresh"]
    asked = ~np.isnan(fresh)
    assert asked.sum() == 250 * 12
    assert _within_binomial(int((fresh == 1).sum()), int(asked.sum()), 1 - loss)


@pytest.mark.parametrize("delay", [1, 3, 5])
def test_a_lossless_delay_makes_every_message_exactly_delay_steps_old(delay):
    res = dmpc.simulate(_si(), TOPO, X0, 60, channel=dmpc.Channel(0.0, delay, 0, stats=True))
    age = res.extras["age_steps"]
    assert age.shape == (60, 4, 4)
    neighbours = ~np.isnan(age)
    active = np.array([graphs.thesis_ch3_switching()[k % 3] > 0 for k in range(60)])
    np.testing.assert_array_equal(neighbours, active)  # NaN exactly where j is not an in-neighbour of i
    assert np.isinf(age[:delay][neighbours[:delay]]).all()  # nothing has arrived yet
    assert (age[delay:][neighbours[delay:]] == delay).all()
    assert res.age_histogram() == {delay: int(neighbours[delay:].sum()), "none": int(neighbours[:delay].sum())}


def test_with_loss_and_delay_the_age_of_the_message_used_is_delay_plus_a_geometric_wait():
    # The link holds the newest message sent at or before k - delay that survived: its age is delay + G with
    # P(G = g) = (1 - loss) loss^g.  The indicator of G = g at k depends on the draws of steps k - delay - g
    # .. k - delay only, so indicators g + 1 or more steps apart are independent and the nearer ones are
    # negatively correlated: the binomial bound is conservative.
    loss, delay = 0.4, 3
    bus = dmpc.InProcessBus(dmpc.Channel(loss, delay, 17, stats=True), N=4)
    steps, ages = 1500, []
    for k in range(steps):
        for j in range(4):
            bus.publish(StateMessage.from_arrays(j, k, [float(k)]))
        for i in range(4):
            got = bus.collect(i, [j for j in range(4) if j != i], k)
            st = bus.stats(i)["age_steps"]
            for j, msg in got.items():
                assert msg.step <= k - delay and st[j] == k - msg.step  # never early; the statistic says so
            if k >= 100:
                ages += [k - msg.step for msg in got.values()]
    ages = np.array(ages)
    n = ages.size
    assert n == (steps - 100) * 12  # after 100 steps every link holds a message (loss^97 is negligible)
    for g in range(3):
        assert _within_binomial(int((ages == delay + g).sum()), n, (1 - loss) * loss**g)
    assert ages.min() == delay


def test_statistics_are_opt_in():
    assert "age_steps" not in dmpc.simulate(_si(), TOPO, X0, 5, channel=dmpc.Channel(0.2, 1, 0)).extras
    assert "age_steps" not in dmpc.simulate(_si(), TOPO, X0, 5).extras
    bus = dmpc.InProcessBus(dmpc.Channel(stats=True))  # N learned from the messages when not given
    bus.publish(StateMessage.from_arrays(0, 0, [1.0]))
    bus.publish(StateMessage.from_arrays(1, 0, [2.0]))
    bus.collect(1, [0], 0)
    st = bus.stats(1)
    assert st["age_steps"].tolist()[0] == 0.0 and np.isnan(st["age_steps"][1]) and bus.stats(1) == {}


# ----------------------------------------------------------------------------- bursts (Gilbert-Elliott)
def test_burst_lengths_match_the_gilbert_elliott_sojourn_times():
    enter, exit_ = 0.05, 0.25
    ch = dmpc.Channel(0.0, 0, 4, burst_enter=enter, burst_exit=exit_, burst_loss=1.0)
    bus = dmpc.InProcessBus(ch)
    steps = 20000
    bursts, gaps, lost, total = [], [], 0, 0
    for j, i in [(j, i) for j in range(4) for i in range(4) if i != j]:
        arrived = np.array([bus.arrives(j, i, k) for k in range(steps)])
        bad = np.array([bus.link_bad(j, i, k) for k in range(steps)])
        np.testing.assert_array_equal(arrived, ~bad)  # Gilbert: lost exactly in the bad state
        bursts += _runs(arrived, False)
        gaps += _runs(arrived, True)
        lost += int((~arrived).sum())
        total += steps
    # Sojourn times are geometric: mean 1/p, variance (1 - p)/p^2.
    for runs, p in ((bursts, exit_), (gaps, enter)):
        m = len(runs)
        assert m > 1000
        assert abs(np.mean(runs) - 1 / p) <= Z * math.sqrt((1 - p) / p**2 / m)
    # The lost share is a correlated mean: bound it with the number of bursts as the effective sample size.
    assert abs(lost / total - ch.mean_loss) <= Z * math.sqrt(ch.mean_loss * (1 - ch.mean_loss) / len(bursts))


def test_loss_inside_and_outside_bursts_follows_the_state():
    ch = dmpc.Channel(0.1, 0, 9, burst_enter=0.1, burst_exit=0.2, burst_loss=0.7)
    bus = dmpc.InProcessBus(ch)
    good = bad = good_ok = bad_ok = 0
    for j, i in ((0, 1), (1, 0), (2, 3), (3, 1)):
        for k in range(8000):
            ok, b = bus.arrives(j, i, k), bus.link_bad(j, i, k)
            bad, bad_ok = bad + b, bad_ok + (b and ok)
            good, good_ok = good + (not b), good_ok + ((not b) and ok)
    assert _within_binomial(good_ok, good, 0.9) and _within_binomial(bad_ok, bad, 0.3)


def test_bursts_do_not_depend_on_the_order_receivers_collect():
    ch = dmpc.Channel(0.2, 2, 3, burst_enter=0.1, burst_exit=0.3, noise=0.5)

    def deliveries(order):
        bus = dmpc.InProcessBus(ch, N=4)
        seen = []
        for k in range(200):
            for j in range(4):
                bus.publish(StateMessage.from_arrays(j, k, [float(j + 10 * k)]))
            for i in order(k):
                got = bus.collect(i, [j for j in range(4) if j != i], k)
                seen.append((k, i, sorted((j, m.step, m.state) for j, m in got.items())))
        return sorted(seen)

    assert deliveries(lambda k: range(4)) == deliveries(lambda k: [3, 1, 0, 2] if k % 2 else [2, 0, 3, 1])
    a = dmpc.simulate(_si(), TOPO, X0, 150, channel=ch)
    b = dmpc.simulate(_si(), TOPO, X0, 150, channel=ch)
    np.testing.assert_array_equal(a.x, b.x)


# ----------------------------------------------------------------------------- measurement noise
def test_measurement_noise_has_the_given_mean_and_variance_and_the_sender_stays_exact():
    sigma = np.array([0.5, 2.0])
    bus = dmpc.InProcessBus(dmpc.Channel(noise=sigma.tolist()), N=4)
    true = np.array([3.0, -1.0])
    errors = []
    for k in range(3000):
        msg = StateMessage.from_arrays(0, k, true)
        bus.publish(msg)
        for i in (1, 2, 3):
            got = bus.collect(i, [0], k)[0]
            errors.append(np.array(got.state) - true)
            assert got.step == k and got.agent == 0
        assert msg.state == tuple(true)  # the sender's message itself is exact
    e = np.array(errors)
    n = e.shape[0]
    assert np.all(np.abs(e.mean(axis=0)) <= Z * sigma / math.sqrt(n))
    assert np.all(np.abs(e.var(axis=0, ddof=1) - sigma**2) <= Z * sigma**2 * math.sqrt(2 / (n - 1)))
    # Independent across receivers; repeated collections of one message by one receiver agree.
    bus.publish(StateMessage.from_arrays(0, 5000, true))
    a1, a2, b = (bus.collect(i, [0], 5000)[0].state for i in (1, 1, 2))
    assert a1 == a2 and a1 != b
    wrong = dmpc.InProcessBus(dmpc.Channel(noise=[1.0, 1.0]))
    wrong.publish(StateMessage.from_arrays(0, 0, [1.0, 2.0, 3.0]))
    with pytest.raises(DimensionError, match=r"Channel.noise has 2 standard deviations, but a message's state has 3"):
        wrong.collect(1, [0], 0)


def test_measurement_noise_reaches_receivers_only():
    # Nobody hears anybody: the agents' own states are exact, so the run is the noise-free one.
    alone = graphs.as_topology(np.zeros((4, 4)))
    quiet = dmpc.simulate(_si(), alone, X0, 20)
    noisy = dmpc.simulate(_si(), alone, X0, 20, channel=dmpc.Channel(noise=5.0, seed=1))
    np.testing.assert_array_equal(quiet.x, noisy.x)
    heard = dmpc.simulate(_si(), TOPO, X0, 200, channel=dmpc.Channel(noise=0.5, seed=1))
    exact = dmpc.simulate(_si(), TOPO, X0, 200)
    assert not np.allclose(heard.x, exact.x)
    assert heard.spread()[-1] < 5.0  # still agree, to within the noise
    leader = dmpc.InProcessBus(dmpc.Channel(noise=5.0))
    leader.publish(StateMessage.from_arrays(LEADER, 0, [1.0]))
    assert leader.collect(0, [LEADER], 0)[LEADER].state == (1.0,)  # the leader's messages are exact


# ----------------------------------------------------------------------------- process noise
def test_process_noise_has_the_given_mean_and_variance():
    model = models.double_integrator(0.1, output="state")
    sigma = np.array([0.01, 0.05])
    plant = NoisyPlant(LinearPlant(model), sigma, seed=2)
    x, u = [np.array([1.0, 0.5])] * 3, [np.array([0.2])] * 3
    clean = [model.A @ xi + model.B @ ui for xi, ui in zip(x, u)]
    w = np.array([np.array(xn) - c for k in range(4000) for xn, c in zip(plant.step(k * 0.1, 0.1, x, u), clean)])
    n = w.shape[0]
    assert np.all(np.abs(w.mean(axis=0)) <= Z * sigma / math.sqrt(n))
    assert np.all(np.abs(w.var(axis=0, ddof=1) - sigma**2) <= Z * sigma**2 * math.sqrt(2 / (n - 1)))
    assert abs(np.corrcoef(w[:-1, 0], w[1:, 0])[0, 1]) < Z / math.sqrt(n)  # white
    again = NoisyPlant(LinearPlant(model), sigma, seed=2).step(0.3, 0.1, x, u)
    np.testing.assert_array_equal(again, plant.step(0.3, 0.1, x, u))  # a function of (seed, step) only
    assert plant.describe()["sigma"] == [0.01, 0.05] and plant.describe()["seed"] == 2


def test_process_noise_in_the_loop_is_reproducible_and_checked():
    mpc = dmpc.CondensedMPC(models.double_integrator(0.1, output="state"), Hp=9, Hu=2)
    x0 = [[10.0, 0.0], [0.0, 0.0], [-2.0, 0.0], [6.0, 0.0]]
    a = dmpc.simulate(mpc, TOPO, x0, 100, dmpc.TeamOptions(plant=NoisyPlant(mpc.plant(), 0.01, seed=5)))
    b = dmpc.simulate(mpc, TOPO, x0, 100, dmpc.TeamOptions(plant=NoisyPlant(mpc.plant(), 0.01, seed=5)))
    c = dmpc.simulate(mpc, TOPO, x0, 100, dmpc.TeamOptions(plant=NoisyPlant(mpc.plant(), 0.01, seed=6)))
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x) and a.meta["plant"]["type"] == "NoisyPlant"
    with pytest.raises(ParameterError, match="sigma must be finite and >= 0"):
        NoisyPlant(mpc.plant(), -0.1)
    with pytest.raises(DimensionError, match=r"sigma has shape \(3,\), but agent 0 has 2 states"):
        dmpc.simulate(mpc, TOPO, x0, 2, dmpc.TeamOptions(plant=NoisyPlant(mpc.plant(), [0.1, 0.1, 0.1])))


# ----------------------------------------------------------------------------- dropout (extends test_honest)
def test_dropout_over_a_lossy_channel_stops_and_resumes_the_record_and_the_messages():
    ch = dmpc.Channel(0.2, 1, 3, stats=True)
    res = dmpc.simulate(_si(), TOPO, X0, 300, dmpc.TeamOptions(dropout={3: (20, 120)}, max_age=20), channel=ch)
    alive = res.alive
    assert alive[:20, 3].all() and not alive[20:120, 3].any() and alive[120:, 3].all()
    assert np.isnan(res.x[20:120, 3]).all() and np.isfinite(res.x[120:, 3]).all()
    fresh = res.extras["fresh"]
    assert np.isnan(fresh[20:120, 3]).all()  # it collects nothing while it is away
    assert not (fresh[21:120, :, 3] == 1).any()  # and nobody hears anything new from it
    assert (fresh[121:140, :, 3] == 1).any()  # after one step of delay its messages arrive again
    # The three others agree while it is away (measured over the agents in the team), then all four.
    assert res.spread()[110] < 0.01 * res.spread()[0] and res.spread()[-1] < 0.01 * res.spread()[0]
    edges = fm.received_graphs(res, max_age=20)
    assert not edges[21:120, :, 3].any() and edges[130:, :, 3].any()


def test_when_the_hub_leaves_the_rest_cannot_agree_and_the_condition_says_so():
    ch = dmpc.Channel(0.0, 0, 0, stats=True)
    res = dmpc.simulate(_si(), TOPO, X0, 200, dmpc.TeamOptions(dropout={1: 10}, max_age=20), channel=ch)
    check = fm.check_condition(res, window=50, max_age=20)
    assert check["condition"] is False and check["checked_from_step"] == 10
    assert res.spread()[-1] > 0.01 * res.spread()[0]  # agent 0 hears nobody once the hub's message is too old
    leaf = dmpc.simulate(_si(), TOPO, X0, 200, dmpc.TeamOptions(dropout={3: 10}, max_age=20), channel=ch)
    assert fm.check_condition(leaf, window=50, max_age=20)["condition"] is True
    assert leaf.spread()[-1] < 0.01 * leaf.spread()[0]


# ----------------------------------------------------------------------------- the condition
def test_rooted_and_joint_windows_on_known_graphs():
    chain = graphs.thesis_ch3_switching()[0] > 0
    half1 = np.zeros((4, 4), bool)
    half1[1, 0] = half1[3, 2] = True  # 0 -> 1, 2 -> 3: two components
    half2 = np.zeros((4, 4), bool)
    half2[2, 1] = True  # 1 -> 2: joins them with half1
    everyone = np.ones((3, 4), bool)
    got = fm.rooted(np.stack([chain, half1, half2]), everyone)
    assert got.tolist() == [True, False, False]
    without_3 = np.array([[True, True, True, False]])
    assert fm.rooted(half1[None] | half2[None], without_3).tolist() == [True]
    assert fm.rooted(np.zeros((1, 4, 4), bool), np.array([[False, False, True, False]])).tolist() == [True]
    edges = np.stack([half1, half2] * 5)
    w = fm.joint_windows(edges, np.ones((10, 4), bool), window=3)
    assert w.tolist() == [2.0] * 9 + [np.inf]  # the last start has no second step


# ----------------------------------------------------------------------------- the fault matrix
@pytest.mark.slow
def test_fault_matrix_scenario_at_a_tiny_grid(tmp_path):
    from dmpc import scenarios

    out = scenarios.run("fault-matrix", models=["si"], loss=[0.0, 0.3], delay=[1], dropout=["none", "leave:1", "rejoin:3"],
                        seeds=[0, 1], duration_si=15.0, workers=1, progress=False)  # fmt: skip
    assert list(out) == ["si"]
    matrix = out["si"]
    # loss 0 cells run once (every seed gives the same run), loss 0.3 cells once per seed.
    assert len(matrix.rows) == 3 + 3 * 2 and len(matrix.cells) == 6
    by = {(r["loss"], r["dropout"], r["seed"]): r for r in matrix.rows}
    assert by[(0.0, "none", 0)]["consensus"] and by[(0.0, "none", 0)]["condition"]
    assert by[(0.0, "none", 0)]["window_bound_steps"] == 2.0  # nothing arrives at step 0 with one step of delay
    assert not by[(0.3, "leave:1", 1)]["consensus"] and by[(0.3, "leave:1", 1)]["condition"] is False
    assert by[(0.3, "rejoin:3", 0)]["checked_from_step"] == 60
    assert all(r["agree"] for r in matrix.rows) and matrix.summary()["disagreements"] == 0
    assert by[(0.3, "none", 0)]["fresh_rate"] < by[(0.0, "none", 0)]["fresh_rate"] <= 1.0
    saved = matrix.save(tmp_path / "si")
    with open(saved / "runs.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 9 and set(fm.COLUMNS) <= set(rows[0])

    def spelled(rs):
        return [{k: "nan" if isinstance(v, float) and math.isnan(v) else v for k, v in r.items()} for r in rs]

    assert spelled(fm.read_csv(saved / "runs.csv")) == spelled(matrix.rows)  # read back exactly, types included
    assert "agent 1 leaves" in (saved / "table.md").read_text()
    assert '"versions"' in (saved / "meta.json").read_text()
    fig = matrix.plot()
    assert len(fig.axes) == 4  # three panels and the colour bar
    with pytest.raises(ParameterError, match="dropout"):
        fm.build_cells(["si"], [0.0], [0], ["leave:9"])


def test_fault_matrix_cli_run(tmp_path, capsys):
    from dmpc.cli import main

    args = ["run", "fault-matrix", "--out", str(tmp_path), "--set", "models=si", "--set", "loss=[0.0]", "--set",
            "delay=[0]", "--set", "dropout=none", "--set", "duration_si=8.0", "--set", "workers=1"]  # fmt: skip
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "fault-matrix" in text and "disagreements" in text
    assert (tmp_path / "si" / "runs.csv").exists() and (tmp_path / "fault_matrix_si.png").exists()
    (row,) = fm.read_csv(tmp_path / "si" / "runs.csv")
    assert row["consensus"] is True and row["condition"] is True and row["agree"] is True and row["max_age"] == 20
    assert row["steps"] == 80 and row["final_spread"] <= row["tol"] == pytest.approx(2.6)
    (cell,) = fm.read_csv(tmp_path / "si" / "cells.csv")
    assert cell["runs"] == cell["consensus_runs"] == 1 and cell["max_final_spread"] == row["final_spread"]
    bad = tmp_path / "bad.csv"
    bad.write_text("model,loss\nsi,0.1\n")
    with pytest.raises(ParameterError, match="not a fault-matrix table, missing the columns"):
        fm.read_csv(bad)
    bad.write_text((tmp_path / "si" / "runs.csv").read_text().replace(",True,", ",yes,", 1))
    with pytest.raises(ParameterError, match="line 2: column 'consensus' has the value 'yes'"):
        fm.read_csv(bad)


@pytest.mark.slow
def test_fault_matrix_script_quick_grid(tmp_path):
    from experiments import fault_matrix as script

    out = tmp_path / "fm"
    assert script.main(["--models", "si", "--loss", "0", "0.5", "--delay", "3", "--dropout", "none", "rejoin:1",
                        "--seeds", "0", "1", "--duration-si", "20", "--workers", "2", "--out", str(out),
                        "--no-progress"]) == 0  # fmt: skip
    names = {p.name for p in out.iterdir()}
    assert {"runs.csv", "cells.csv", "table.md", "fault_matrix.json", "heatmap_si.png"} <= names
    with open(out / "cells.csv", newline="") as fh:
        cells = list(csv.DictReader(fh))
    assert len(cells) == 4 and all(int(c["consensus_runs"]) == int(c["runs"]) for c in cells)
