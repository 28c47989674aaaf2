"""Fleet files as an unlucky user or an attacker writes them: every fault is a ParameterError naming its key.

Two parts: crafted cases (the ones the issue lists and their neighbours), and property-based tests
(hypothesis) that put random values of every type and range into every key of a valid file, drop
required keys, add unknown ones, or draw whole random documents: the loader either returns a valid
fleet (checked against the schema's ranges here, independently) or raises ``ParameterError`` whose
message names the key, and never anything else.  No process starts here.
"""

from __future__ import annotations

import copy
import datetime
import math
import re
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
tomli_w = pytest.importorskip("tomli_w")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import dmpc  # noqa: E402
from dmpc.runtime import load_fleet  # noqa: E402

pytestmark = pytest.mark.runtime

BASE = {
    "name": "pair",
    "steps": 20,
    "mode": "free",
    "rate": 20.0,
    "timeout": 2.0,
    "max_age": 3,
    "start_timeout": 30.0,
    "finish_timeout": 1.0,
    "topology": {"kind": "fixed", "graphs": [[0, 1], [1, 0]]},
    "controllers": {
        "si": {"type": "CondensedMPC", "Hp": 4, "Hu": 2, "model": {"kind": "single_integrator", "T": 0.05}}
    },
    "agents": [
        {"controller": "si", "x0": [1.0], "endpoint": "127.0.0.2:7447"},
        {"controller": "si", "x0": [-1.0], "endpoint": "127.0.0.3:7447"},
    ],
    "recorder": {"endpoint": "127.0.0.4:7447", "mcap": False, "required": True},
    "security": {"auth": "ed25519", "step_window": 100},
}
LEADER = {"kind": "constant", "value": [0.5], "endpoint": "127.0.0.5:7447"}


def _write(tmp_path: Path, doc: dict, name: str = "fleet.toml") -> Path:
    path = tmp_path / name
    path.write_text(tomli_w.dumps(doc))
    return path


def _set(doc: dict, where: tuple, value: object) -> dict:
    out = copy.deepcopy(doc)
    node = out
    for key in where[:-1]:
        node = node[key]
    node[where[-1]] = value
    return out


def _drop(doc: dict, where: tuple) -> dict:
    out = copy.deepcopy(doc)
    node = out
    for key in where[:-1]:
        node = node[key]
    del node[where[-1]]
    return out


def test_the_base_file_loads(tmp_path):
    fleet = load_fleet(_write(tmp_path, BASE))
    assert fleet.team.N == 2 and fleet.period == pytest.approx(0.05) and fleet.secured
    assert fleet.keys == tmp_path / "pair.keys"
    lead = load_fleet(_write(tmp_path, {**BASE, "leader": LEADER, "agents": [{**BASE["agents"][0], "pinning": 1.0},
                                                                          BASE["agents"][1]]}))  # fmt: skip
    assert lead.endpoints["leader"] == "127.0.0.5:7447"


# ----------------------------------------------------------------------------- crafted cases
CASES = [
    # (where, value, a word the message must hold)
    (("agents", 0, "x0"), "abc", "x0"),
    (("agents", 0, "x0"), 1.0, "x0"),
    (("agents", 0, "x0"), [], "x0"),
    (("agents", 0, "x0"), [1.0, 2.0], "x0"),  # the wrong size
    (("agents", 0, "x0"), [math.nan], "x0"),
    (("agents", 0, "x0"), [math.inf], "x0"),
    (("agents", 0, "x0"), [True], "x0"),
    (("agents", 0, "x0"), [[1.0]], "x0"),
    (("agents", 0, "u0"), [1.0, 2.0], "u0"),
    (("agents", 0, "offset"), [0.5], "offset"),  # offsets for one agent only
    (("agents", 0, "pinning"), "lots", "pinning"),
    (("agents", 0, "pinning"), -1.0, "pinning"),
    (("agents", 0, "pinning"), math.nan, "pinning"),
    (("agents", 0, "pinning"), 1.0, "pinning"),  # a pinning without a leader
    (("agents", 0, "controller"), "nope", "controller"),
    (("agents", 0, "controller"), 3, "controller"),
    (("agents", 0, "endpoint"), "localhost", "endpoint"),
    (("agents", 0, "endpoint"), "127.0.0.2:0", "endpoint"),
    (("agents", 0, "endpoint"), "127.0.0.2:70000", "endpoint"),
    (("agents", 0, "endpoint"), "bad host:7447", "endpoint"),
    (("agents", 0, "endpoint"), "127.0.0.3:7447", "endpoint"),  # the same as agent 1's
    (("agents", 0, "endpoint"), 7447, "endpoint"),
    (("agents", 0, "id"), 1, "id"),
    (("agents", 0, "colour"), "red", "colour"),
    (("agents",), [], "agents"),
    (("agents",), {"controller": "si"}, "agents"),
    (("agents",), [1, 2], "agents"),
    (("topology", "graphs"), [[]], "graphs"),
    (("topology", "graphs"), 5, "graphs"),
    (("topology", "graphs"), [], "graphs"),
    (("topology", "graphs"), [[0, 1]], "graphs"),
    (("topology", "graphs"), [[0, -1], [1, 0]], "graphs"),
    (("topology", "graphs"), [[0, math.nan], [1, 0]], "graphs"),
    (("topology", "graphs"), [[0, "x"], [1, 0]], "graphs"),
    (("topology", "graphs"), [[[0, 1], [1, 0]], [[0, 1]]], "graphs"),
    (("topology", "kind"), "sometimes", "kind"),
    (("topology", "kind"), "schedule", "indices"),
    (("topology", "dwell"), 0, "dwell"),
    (("topology", "dwell"), 1.5, "dwell"),
    (("topology", "seed"), -1, "seed"),
    (("topology", "library"), "nope", "library"),
    (("topology", "library"), "_private", "library"),
    (("topology", "library"), "from_description", "library"),
    (("topology", "library"), "Topology", "library"),
    (("topology",), 5, "topology"),
    (("recorder",), 5, "recorder"),
    (("recorder", "mcap"), "yes", "mcap"),
    (("recorder", "required"), 1, "required"),
    (("recorder", "endpoint"), "127.0.0.2:7447", "endpoint"),
    (("security",), "on", "security"),
    (("security", "auth"), "rsa", "auth"),
    (("security", "step_window"), 0, "step_window"),
    (("security", "step_window"), 10**30, "step_window"),
    (("security", "keys"), 5, "keys"),
    (("security", "insecure"), "yes", "insecure"),
    (("security", "enabled"), "sometimes", "enabled"),
    (("insecure",), 1, "insecure"),
    (("timeout",), math.nan, "timeout"),
    (("timeout",), math.inf, "timeout"),
    (("timeout",), 0.0, "timeout"),
    (("timeout",), -1.0, "timeout"),
    (("timeout",), "2", "timeout"),
    (("start_timeout",), math.inf, "start_timeout"),
    (("finish_timeout",), -0.5, "finish_timeout"),
    (("finish_timeout",), math.nan, "finish_timeout"),
    (("rate",), 1e9, "rate"),
    (("rate",), 0.0, "rate"),
    (("rate",), 1e-300, "rate"),  # a step every 1e300 s: a run that never ends
    (("controllers", "si", "model"), {"kind": "single_integrator", "T": 0.1, "dim": 10**6}, "model.dim"),
    (("rate",), math.nan, "rate"),
    (("rate",), True, "rate"),
    (("steps",), 0, "steps"),
    (("steps",), -5, "steps"),
    (("steps",), 1.5, "steps"),
    (("steps",), 10**12, "steps"),
    (("steps",), "100", "steps"),
    (("max_age",), -1, "max_age"),
    (("mode",), "sometimes", "mode"),
    (("mode",), 5, "mode"),
    (("name",), "../../etc/evil", "name"),
    (("name",), "/etc/evil", "name"),
    (("name",), "a/b", "name"),
    (("name",), "..", "name"),
    (("name",), ".hidden", "name"),
    (("name",), "", "name"),
    (("name",), "x" * 65, "name"),
    (("name",), "tab\tname", "name"),
    (("name",), 5, "name"),
    (("description",), 5, "description"),
    (("exchange",), "everything", "exchange"),
    (("weighted",), "yes", "weighted"),
    (("solver_settings",), 5, "solver_settings"),
    (("collision_graph",), "some", "collision_graph"),
    (("collision_graph",), [[0, 1]], "collision_graph"),
    (("controllers",), {}, "controllers"),
    (("controllers",), 5, "controllers"),
    (("controllers", "si"), 5, "controllers.si"),
    (("controllers", "si", "Hp"), 10**9, "Hp"),
    (("controllers", "si", "Hp"), 0, "Hp"),
    (("controllers", "si", "Hp"), "6", "Hp"),
    (("controllers", "si", "Hu"), 10**9, "Hu"),
    (("controllers", "si", "type"), "Nope", "controllers.si"),
    (("controllers", "si", "model"), {"kind": "single_integrator", "T": math.nan}, "controllers.si"),
    (("controllers", "si", "Q"), "x", "controllers.si"),
    (("rates",), 10.0, "rates"),  # a typo
]


@pytest.mark.parametrize("where, value, word", CASES, ids=[f"{'.'.join(map(str, w))}={v!r}"[:60] for w, v, _ in CASES])
def test_a_bad_value_is_refused_naming_its_key(tmp_path, where, value, word):
    path = _write(tmp_path, _set(BASE, where, value))
    with pytest.raises(dmpc.ParameterError, match=re.escape(word)) as info:
        load_fleet(path)
    assert path.name in str(info.value)


@pytest.mark.parametrize("where", [("agents", 0, "x0"), ("agents", 0, "endpoint"), ("agents", 0, "controller"),
                                   ("topology",), ("controllers",), ("agents",)])  # fmt: skip
def test_a_missing_required_key_is_named(tmp_path, where):
    with pytest.raises(dmpc.ParameterError, match=re.escape(str(where[-1]))):
        load_fleet(_write(tmp_path, _drop(BASE, where)))


LEADER_CASES = [
    ({"kind": "wobbly"}, "kind"),
    ({"kind": "constant"}, "value"),
    ({"kind": "constant", "value": "x"}, "value"),
    ({"kind": "constant", "value": [math.nan]}, "value"),
    ({"kind": "constant", "value": [0.0], "v": 1.0}, "v"),  # a key of another kind
    ({"kind": "function", "ref": "no_such_module_xyz:f"}, "ref"),
    ({"kind": "function", "ref": "os"}, "ref"),
    ({"kind": "function", "ref": "math:no_such_function"}, "ref"),
    ({"kind": "function", "ref": "math:pi"}, "ref"),  # not a function
    ({"kind": "unicycle"}, "v"),
    ({"kind": "unicycle", "v": 1e9}, "v"),
    ({"kind": "unicycle", "v": 0.2, "pose": [0.0, 0.0]}, "pose"),
    ({"kind": "unicycle", "v": 0.2, "omega": math.inf}, "omega"),
    ({"kind": "constant", "value": [0.0], "endpoint": "127.0.0.2:7447"}, "endpoint"),  # agent 0's
    ("there", "leader"),
]


@pytest.mark.parametrize("leader, word", LEADER_CASES, ids=[repr(c)[:50] for c, _ in LEADER_CASES])
def test_a_bad_leader_is_refused_naming_its_key(tmp_path, leader, word):
    doc = {**copy.deepcopy(BASE), "leader": leader}
    doc["agents"][0]["pinning"] = 1.0
    with pytest.raises(dmpc.ParameterError, match=re.escape(word)):
        load_fleet(_write(tmp_path, doc))


RAW = [
    ("utf-16", lambda: tomli_w.dumps(BASE).encode("utf-16"), "UTF-8"),
    ("latin-1 name", lambda: tomli_w.dumps(BASE).replace('"pair"', '"caf\u00e9"').encode("latin-1"), "UTF-8"),
    ("binary", lambda: bytes(range(256)) * 4, "UTF-8"),
    ("torn mid-string", lambda: tomli_w.dumps(BASE).encode().split(b"127.0.0.3")[0] + b"127.0", "TOML"),
    ("torn at a line", lambda: b"\n".join(tomli_w.dumps(BASE).encode().splitlines()[:12]), "TOML|is required"),
    ("empty", lambda: b"", "is required"),
    ("not toml", lambda: b"{ this is json: 1 }", "TOML"),
    ("duplicate key", lambda: b'name = "a"\nname = "b"\n', "TOML"),
    ("json", lambda: b'{"name": "pair"}', "TOML"),
]


@pytest.mark.parametrize("what, data, word", RAW, ids=[r[0] for r in RAW])
def test_a_file_that_is_not_utf8_toml_is_named(tmp_path, what, data, word):
    path = tmp_path / "fleet.toml"
    path.write_bytes(data())
    with pytest.raises(dmpc.ParameterError, match=word) as info:
        load_fleet(path)
    assert str(path) in str(info.value) or path.name in str(info.value)


def test_a_bom_is_accepted_and_unreadable_paths_are_named(tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + tomli_w.dumps(BASE).encode())
    assert load_fleet(path).team.N == 2
    for bad in (tmp_path / "missing.toml", tmp_path):
        with pytest.raises(dmpc.ParameterError, match="cannot be read"):
            load_fleet(bad)


def test_the_name_becomes_no_path_outside_the_fleet_folder(tmp_path):
    fleet = load_fleet(_write(tmp_path, {**BASE, "name": "ok-name_1.2"}))
    assert fleet.keys.parent == tmp_path and fleet.keys.name == "ok-name_1.2.keys"
    # Without a name the stem is the name, so an unsafe stem is named too.
    with pytest.raises(dmpc.ParameterError, match="name"):
        load_fleet(_write(tmp_path, _drop(BASE, ("name",)), "bad..stem.toml"))


def test_contradictory_security_is_refused_and_the_old_spelling_still_works(tmp_path):
    with pytest.raises(dmpc.ParameterError, match="contradictory"):
        load_fleet(_write(tmp_path, {**BASE, "insecure": True, "security": {"insecure": False}}))
    with pytest.raises(dmpc.ParameterError, match="contradictory"):
        load_fleet(_write(tmp_path, {**BASE, "insecure": False, "security": {"enabled": False}}))
    assert load_fleet(_write(tmp_path, {**BASE, "security": {"enabled": False}})).insecure
    assert load_fleet(_write(tmp_path, {**BASE, "insecure": True})).insecure
    assert load_fleet(_write(tmp_path, {**BASE, "security": {"enabled": True}})).secured


def test_command_line_overrides_are_checked_and_move_endpoints(tmp_path):
    path = _write(tmp_path, BASE)
    moved = load_fleet(path, port_base=9000)
    assert moved.endpoints == {"0": "127.0.0.2:9000", "1": "127.0.0.3:9001", "recorder": "127.0.0.4:9002"}
    one = load_fleet(path, endpoints={"recorder": "127.0.0.9:9100"})
    assert one.endpoints["recorder"] == "127.0.0.9:9100" and one.endpoints["0"] == "127.0.0.2:7447"
    for kwargs, word in (({"steps": 0}, "--steps"), ({"steps": 2.5}, "--steps"), ({"mode": "sync"}, "--mode"),
                         ({"port_base": 65535}, "--port-base"), ({"port_base": 0}, "--port-base"),
                         ({"endpoints": {"7": "127.0.0.2:1"}}, "--endpoint 7"),
                         ({"endpoints": {"0": "nohost"}}, "--endpoint 0"),
                         ({"endpoints": {"0": "127.0.0.3:7447"}}, "share")):  # fmt: skip
        with pytest.raises(dmpc.ParameterError, match=re.escape(word)):
            load_fleet(path, **kwargs)


# ----------------------------------------------------------------------------- property-based
def _values() -> st.SearchStrategy:
    scalars = st.one_of(
        st.integers(min_value=-(2**63), max_value=2**63 - 1),
        st.sampled_from([0, 1, -1, 2, 10**9, 10**18]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([0.0, -0.0, 1e-300, 1e300, math.nan, math.inf, -math.inf, 0.5]),
        st.booleans(),
        st.text(max_size=20),
        st.sampled_from(["", "../../etc/evil", "127.0.0.2:7447", "lockstep", "free", "ed25519", "si", "auto",
                         "x:y", "[::1]:80", "\u00e9", "a" * 100]),
        st.datetimes(min_value=datetime.datetime(1970, 1, 2), max_value=datetime.datetime(2100, 1, 1)),
    )  # fmt: skip
    return st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                         st.dictionaries(st.text(max_size=8), inner, max_size=3)),
                        max_leaves=12)  # fmt: skip


def _paths(doc: dict) -> list[tuple]:
    """Every key path of a document (into tables and into the agents' tables)."""
    out: list[tuple] = []

    def walk(node: object, prefix: tuple) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                out.append((*prefix, k))
                if k not in ("model",):
                    walk(v, (*prefix, k))
        elif isinstance(node, list) and prefix == ("agents",):
            for i, v in enumerate(node):
                walk(v, (*prefix, i))

    walk(doc, ())
    return out


BASE_WITH_LEADER = {**copy.deepcopy(BASE), "leader": LEADER}
BASE_WITH_LEADER["agents"][0]["pinning"] = 1.0
PATHS = _paths(BASE) + [p for p in _paths(BASE_WITH_LEADER) if p[0] == "leader" or p[-1] == "pinning"]
EXTRA_KEYS = [("agents", 0, "pinning"), ("agents", 1, "u0"), ("agents", 0, "offset"), ("topology", "library"),
              ("topology", "dwell"), ("topology", "indices"), ("topology", "seed"), ("security", "keys"),
              ("security", "insecure"), ("security", "enabled"), ("insecure",), ("exchange",), ("weighted",),
              ("leader_preview",), ("solver",), ("solver_settings",), ("collision_graph",),
              ("estimate_disturbance",), ("description",)]  # fmt: skip
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")


def _check_loaded(fleet, doc: dict) -> None:
    """A fleet that loaded is valid by the schema's ranges (checked here, not by the loader's code)."""
    assert NAME.fullmatch(fleet.name) and ".." not in fleet.name
    assert fleet.keys.parent.resolve() == Path(fleet.path).parent.resolve() or "keys" in doc.get("security", {})
    assert isinstance(fleet.steps, int) and 1 <= fleet.steps <= 10**9
    for value, lo, hi in ((fleet.timeout, 0, 3600), (fleet.start_timeout, 0, 86400), (fleet.finish_timeout, 0, 3600)):
        assert math.isfinite(value) and lo <= value <= hi
    assert fleet.rate is None or 1 / 900 <= fleet.rate <= 1000
    assert fleet.mode in ("lockstep", "free") and (fleet.mode != "free" or fleet.rate is not None)
    assert len(set(fleet.endpoints.values())) == len(fleet.endpoints)
    for address in fleet.endpoints.values():
        host, _, port = address.rpartition(":")
        assert host and 0 < int(port) < 65536
    for a in fleet.team.agents:
        assert all(math.isfinite(v) for v in a.x) and all(math.isfinite(v) for v in a.u_prev)
    assert isinstance(fleet.secured, bool) and isinstance(fleet.step_window, int) and fleet.step_window >= 1


def _load_or_named_error(tmp_path: Path, doc: dict, key: object) -> None:
    try:
        path = _write(tmp_path, doc)
    except (TypeError, ValueError):
        return  # tomli_w cannot write it (not a TOML document): nothing to load
    try:
        fleet = load_fleet(path)
    except dmpc.ParameterError as exc:
        keys = key if isinstance(key, tuple) else (key,)
        named = key is None or any(str(k) in str(exc) or repr(str(k)) in str(exc) for k in keys)
        assert named, f"the error does not name {key!r}: {exc}"
        assert path.name in str(exc) or str(path) in str(exc), f"the error does not name the file: {exc}"
        return
    _check_loaded(fleet, doc)


SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(where=st.sampled_from(PATHS + EXTRA_KEYS), value=_values(), leader=st.booleans())
def test_any_value_in_any_key_loads_a_valid_fleet_or_names_the_key(tmp_path, where, value, leader):
    base = BASE_WITH_LEADER if leader or where[0] == "leader" else BASE
    try:
        doc = _set(base, where, value)
    except (KeyError, IndexError, TypeError):
        return
    _load_or_named_error(tmp_path, doc, _expected(where))


def _expected(where: tuple) -> str:
    """The words the error must hold: the key; for a controller's own parameters, its table
    (``dmpc.controllers.build`` checks those)."""
    if where[0] == "controllers" and len(where) > 2:
        return f"controllers.{where[1]}"
    return "agents" if isinstance(where[-1], int) else str(where[-1])


@SETTINGS
@given(where=st.sampled_from(PATHS), extra=st.text(min_size=1, max_size=10), value=_values())
def test_a_dropped_or_unknown_key_is_named(tmp_path, where, extra, value):
    base = BASE_WITH_LEADER if where[0] == "leader" or where[-1] == "pinning" else BASE
    _load_or_named_error(tmp_path, _drop(base, where), tuple(w for w in where if not isinstance(w, int)))
    doc = copy.deepcopy(base)
    node = doc
    for key in where[:-1]:
        node = node[key]
    if isinstance(node, dict) and extra not in node and extra.strip() and where[-2:-1] != ("controllers",):
        node[extra] = value  # an unknown key next to a known one
        _load_or_named_error(tmp_path, doc, extra)


@SETTINGS
@given(doc=st.dictionaries(st.sampled_from([*BASE, "leader", "insecure", "x"]), _values(), max_size=8))
def test_a_random_document_is_a_named_error_never_a_crash(tmp_path, doc):
    _load_or_named_error(tmp_path, doc, None)


@pytest.mark.parametrize("items, word", [(["0"], "NAME=HOST:PORT"), (["=127.0.0.2:1"], "NAME=HOST:PORT"),
                                         (["0="], "NAME=HOST:PORT"), (["0=a:1", "0=b:2"], "twice")])  # fmt: skip
def test_endpoint_arguments_are_checked(items, word):
    from dmpc.runtime.commands import endpoint_overrides

    with pytest.raises(dmpc.ParameterError, match=word):
        endpoint_overrides(items)
    assert endpoint_overrides(["recorder=127.0.0.9:1", "2=[::1]:7"]) == {"recorder": "127.0.0.9:1", "2": "[::1]:7"}


@pytest.mark.parametrize("run", ["", "../x", "a b", "x" * 200, "-lead", "new\nline"])
def test_a_run_identity_is_a_safe_name(run):
    from dmpc.transports.zenoh import check_run_id, new_run_id

    with pytest.raises(dmpc.ParameterError, match="run"):
        check_run_id(run)
    fresh = {new_run_id("my fleet/../x") for _ in range(50)}
    assert len(fresh) == 50 and all(check_run_id(r) == r and "/" not in r for r in fresh)
