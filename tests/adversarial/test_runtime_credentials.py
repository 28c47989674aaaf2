"""Credentials as an unlucky operator or an attacker leaves them: every fault is one line, before anything starts.

A fleet's keys directory is damaged the ways it happens (a missing or torn file, a key readable by others,
another fleet's files, an expired or swapped certificate, a swapped key) and checked: each fault is one
line naming the member, the file and what is wrong (``CredentialError``), never a handshake that waits
out its timeout.  ``create_keys`` refuses what would make unusable credentials and writes a set whole or
not at all, one winner among concurrent creators.  The last tests run the commands: ``dmpc agent``
without keys mints none, ``dmpc fleet up`` refuses a partial set and starts nothing.
"""

from __future__ import annotations

import datetime
import json
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("zenoh")
pytest.importorskip("cryptography")

import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization

import dmpc
from dmpc.runtime import load_fleet
from dmpc.runtime.security import (
    MANIFEST,
    CredentialError,
    check_credentials,
    check_member,
    create_keys,
)

from .fleet_support import cli, nothing_left_behind, procs_with, si_fleet  # noqa: F401

pytestmark = pytest.mark.runtime

HOSTS = {"0": "127.0.0.2", "1": "127.0.0.3", "recorder": "127.0.0.4"}


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("keys")
    alpha = base / "alpha.keys"
    beta = base / "beta.keys"
    create_keys(alpha, HOSTS, fleet="alpha")
    create_keys(beta, HOSTS, fleet="beta")
    return {"alpha": alpha, "beta": beta}


@pytest.fixture
def keys(pristine, tmp_path) -> Path:
    out = tmp_path / "alpha.keys"
    shutil.copytree(pristine["alpha"], out)  # copies the modes too
    os.chmod(out, 0o700)
    return out


def _faults(directory: Path, members: dict | None = None, auth: str = "ed25519") -> list[str]:
    with pytest.raises(CredentialError) as info:
        check_credentials(directory, members or HOSTS, fleet="alpha", auth=auth)
    assert str(info.value) == "\n".join(info.value.faults)
    return info.value.faults


def _one(faults: list[str], member: str, file: str, what: str) -> None:
    """Exactly the named fault: one line, the member first, then the file, then what is wrong."""
    lines = [f for f in faults if file in f]
    assert lines, faults
    assert any(line.startswith(f"{member}: ") and what in line for line in lines), (member, file, what, faults)


def _reissue(keys: Path, cn: str, *, before: datetime.datetime, after: datetime.datetime) -> None:
    """Re-sign member ``cn``'s certificate with the fleet's CA for other validity dates."""
    ca_key = serialization.load_pem_private_key((keys / "ca.key").read_bytes(), None)
    ca = x509.load_pem_x509_certificate((keys / "ca.pem").read_bytes())
    old = x509.load_pem_x509_certificate((keys / f"{cn}.tls.pem").read_bytes())
    builder = (x509.CertificateBuilder().subject_name(old.subject).issuer_name(ca.subject)
               .public_key(old.public_key()).serial_number(x509.random_serial_number())
               .not_valid_before(before).not_valid_after(after))  # fmt: skip
    for ext in old.extensions:
        builder = builder.add_extension(ext.value, ext.critical)
    (keys / f"{cn}.tls.pem").write_bytes(builder.sign(ca_key, hashes.SHA256()).public_bytes(serialization.Encoding.PEM))


def test_pristine_credentials_pass_and_are_private(keys):
    check_credentials(keys, HOSTS, fleet="alpha")
    check_credentials(keys, HOSTS, fleet="alpha", auth="hmac")
    assert os.stat(keys).st_mode & 0o777 == 0o700
    for path in keys.iterdir():
        if path.suffix in (".key", ".hmac"):
            assert path.stat().st_mode & 0o777 == 0o600, path


NOW = datetime.datetime.now(datetime.timezone.utc)
DAMAGE = [
    # (id, damage(keys, beta), member, file, what is said)
    ("missing tls.key", lambda k, b: (k / "agent-1.tls.key").unlink(), "agent 1", "agent-1.tls.key", "missing"),
    ("missing sign.key", lambda k, b: (k / "agent-0.sign.key").unlink(), "agent 0", "agent-0.sign.key", "missing"),
    ("missing tls.pem", lambda k, b: (k / "recorder.tls.pem").unlink(), "recorder", "recorder.tls.pem", "missing"),
    ("missing ca.pem", lambda k, b: (k / "ca.pem").unlink(), "agent 0", "ca.pem", "missing"),
    ("missing manifest", lambda k, b: (k / MANIFEST).unlink(), "fleet 'alpha'", MANIFEST, "partial"),
    ("key readable by others", lambda k, b: os.chmod(k / "agent-1.tls.key", 0o644), "agent 1", "agent-1.tls.key",
     "accessible by others"),
    ("key readable by the group", lambda k, b: os.chmod(k / "agent-0.sign.key", 0o640), "agent 0",
     "agent-0.sign.key", "accessible by others"),
    ("ca.key readable by others", lambda k, b: os.chmod(k / "ca.key", 0o604), "agent 0", "ca.key",
     "accessible by others"),
    ("directory writable by others", lambda k, b: os.chmod(k, 0o777), "fleet 'alpha'", "alpha.keys",
     "writable by others"),
    ("another fleet's directory", lambda k, b: (shutil.rmtree(k), shutil.copytree(b, k)), "fleet 'alpha'", MANIFEST,
     "fleet 'beta'"),
    ("another fleet's certificate and key", lambda k, b: [shutil.copy2(b / f, k / f) for f in
     ("agent-1.tls.pem", "agent-1.tls.key")], "agent 1", "agent-1.tls.pem", "not issued by this fleet's CA"),
    ("another fleet's CA", lambda k, b: shutil.copy2(b / "ca.pem", k / "ca.pem"), "agent 0", "ca.pem",
     "not this fleet's CA"),
    ("swapped TLS keys", lambda k, b: _swap(k / "agent-0.tls.key", k / "agent-1.tls.key"), "agent 0",
     "agent-0.tls.key", "not the private key"),
    ("swapped signing keys", lambda k, b: _swap(k / "agent-0.sign.key", k / "agent-1.sign.key"), "agent 1",
     "agent-1.sign.key", "not the key of the manifest's public key"),
    ("swapped certificates", lambda k, b: _swap(k / "agent-0.tls.pem", k / "agent-1.tls.pem"), "agent 0",
     "agent-0.tls.pem", "issued to ['agent-1']"),
    ("expired certificate", lambda k, b: _reissue(k, "agent-1", before=NOW - datetime.timedelta(days=30),
     after=NOW - datetime.timedelta(days=1)), "agent 1", "agent-1.tls.pem", "expired"),
    ("certificate not yet valid", lambda k, b: _reissue(k, "recorder", before=NOW + datetime.timedelta(days=2),
     after=NOW + datetime.timedelta(days=30)), "recorder", "recorder.tls.pem", "not valid before"),
    ("torn private key", lambda k, b: _tear(k / "agent-1.tls.key"), "agent 1", "agent-1.tls.key", "torn"),
    ("torn certificate", lambda k, b: _tear(k / "agent-0.tls.pem"), "agent 0", "agent-0.tls.pem", "torn"),
    ("torn manifest", lambda k, b: _tear(k / MANIFEST), "fleet 'alpha'", MANIFEST, "torn"),
    ("empty signing key", lambda k, b: (k / "agent-0.sign.key").write_bytes(b""), "agent 0", "agent-0.sign.key",
     "torn"),
    ("a public key edited in the manifest", lambda k, b: _edit_manifest(k, "1", "ed25519", "00" * 32), "agent 1",
     "agent-1.sign.key", "manifest's public key"),
    ("a member dropped from the manifest", lambda k, b: _drop_member(k, "recorder"), "recorder", MANIFEST,
     "no credentials for it"),
]  # fmt: skip


def _swap(a: Path, b: Path) -> None:
    tmp = a.with_suffix(".swap")
    os.rename(a, tmp)
    os.rename(b, a)
    os.rename(tmp, b)


def _tear(path: Path) -> None:
    data = path.read_bytes()
    mode = path.stat().st_mode
    path.write_bytes(data[: len(data) // 2])
    os.chmod(path, mode & 0o777)


def _edit_manifest(keys: Path, member: str, field: str, value: object) -> None:
    doc = json.loads((keys / MANIFEST).read_text())
    doc["members"][member][field] = value
    (keys / MANIFEST).write_text(json.dumps(doc))


def _drop_member(keys: Path, member: str) -> None:
    doc = json.loads((keys / MANIFEST).read_text())
    del doc["members"][member]
    (keys / MANIFEST).write_text(json.dumps(doc))


@pytest.mark.parametrize("damage, member, file, what", [d[1:] for d in DAMAGE], ids=[d[0] for d in DAMAGE])
def test_each_credential_fault_is_one_line_naming_member_file_and_fault(
    keys, pristine, damage, member, file, what, monkeypatch
):
    damage(keys, pristine["beta"])

    def no_network(*args, **kwargs):
        raise AssertionError("check_credentials opened a connection: it is a check of files, not a handshake")

    monkeypatch.setattr(socket, "socket", no_network)
    monkeypatch.setattr(zenoh, "open", no_network)
    faults = _faults(keys)
    _one(faults, member, file, what)
    assert all("\n" not in f for f in faults)


def test_hmac_key_faults_are_named(keys):
    (keys / "fleet.hmac").write_text("not hex")
    _one(_faults(keys, auth="hmac"), "agent 0", "fleet.hmac", "not a 256-bit hex key")
    os.chmod(keys / "fleet.hmac", 0o644)
    _one(_faults(keys, auth="hmac"), "agent 1", "fleet.hmac", "accessible by others")
    (keys / "fleet.hmac").unlink()
    _one(_faults(keys, auth="hmac"), "recorder", "fleet.hmac", "missing")
    check_credentials(keys, HOSTS, fleet="alpha")  # Ed25519 does not need it


def test_a_member_moved_to_another_host_is_named(keys):
    faults = check_member(keys, "1", fleet="alpha", host="127.0.0.9")
    assert len(faults) == 1 and faults[0].startswith("agent 1: ") and "not issued for host '127.0.0.9'" in faults[0]
    assert check_member(keys, "1", fleet="alpha", host="127.0.0.3") == []


def test_a_robot_with_only_its_own_files_passes(keys, tmp_path):
    robot = tmp_path / "robot.keys"
    robot.mkdir(mode=0o700)
    for name in ("ca.pem", MANIFEST, "agent-1.tls.pem", "agent-1.tls.key", "agent-1.sign.key"):
        shutil.copy2(keys / name, robot / name)
    assert check_member(robot, "1", fleet="alpha", host="127.0.0.3") == []  # no ca.key, no one else's files
    assert any("agent-0.tls.key" in f for f in check_member(robot, "0", fleet="alpha"))


# ----------------------------------------------------------------------------- create_keys
@pytest.mark.parametrize("days", [0, -1, 1.5, True, "10", None, 10**9])
def test_create_keys_refuses_validities_that_cannot_be_honoured(tmp_path, days):
    with pytest.raises(dmpc.ParameterError, match="days"):
        create_keys(tmp_path / "k", HOSTS, days=days)
    assert not (tmp_path / "k").exists() and not list(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize(
    "members, word",
    [
        ({}, "members"),
        ({"../x": "127.0.0.1"}, "member name"),
        ({"0": ""}, "host"),
        ({"0": "a b"}, "host"),
        ({0: "h"}, "member name"),
    ],
)
def test_create_keys_refuses_members_that_cannot_be_files(tmp_path, members, word):
    with pytest.raises(dmpc.ParameterError, match=word):
        create_keys(tmp_path / "k", members)


def test_create_keys_never_completes_a_partial_set_and_leaves_no_debris(tmp_path, keys):
    partial = tmp_path / "partial.keys"
    partial.mkdir()
    (partial / "agent-0.tls.key").write_text("left over")
    with pytest.raises(dmpc.ParameterError, match="partial"):
        create_keys(partial, HOSTS)
    assert sorted(p.name for p in partial.iterdir()) == ["agent-0.tls.key"]
    with pytest.raises(dmpc.ParameterError, match="already holds"):
        create_keys(keys, HOSTS)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(dmpc.ParameterError, match="not a directory"):
        create_keys(tmp_path / "afile", HOSTS)
    before = json.loads((keys / MANIFEST).read_text())["fleet_id"]
    create_keys(keys, HOSTS, fleet="alpha", overwrite=True)
    assert json.loads((keys / MANIFEST).read_text())["fleet_id"] != before
    check_credentials(keys, HOSTS, fleet="alpha")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no .creating-* or .old-* left


def test_the_longest_fleet_name_makes_usable_credentials(tmp_path):
    name = "n" * 64  # what a fleet file's name may hold (a certificate's common name holds at most 64)
    create_keys(tmp_path / "long.keys", HOSTS, fleet=name)
    check_credentials(tmp_path / "long.keys", HOSTS, fleet=name)
    with pytest.raises(CredentialError, match=f"not of '{name}x'"):
        check_credentials(tmp_path / "long.keys", HOSTS, fleet=name + "x")


def test_concurrent_creators_one_wins_the_others_are_told(tmp_path):
    target = tmp_path / "race.keys"
    results: list[object] = []
    barrier = threading.Barrier(6)

    def create() -> None:
        barrier.wait()
        try:
            results.append(create_keys(target, HOSTS, fleet="race"))
        except dmpc.ParameterError as exc:
            results.append(exc)

    threads = [threading.Thread(target=create) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wins = [r for r in results if isinstance(r, Path)]
    assert len(wins) == 1 and len(results) == 6, results
    assert all("already holds" in str(r) or "another process" in str(r) for r in results if r not in wins)
    check_credentials(target, HOSTS, fleet="race")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


# ----------------------------------------------------------------------------- the commands
slow = pytest.mark.slow


@slow
def test_an_agent_without_keys_mints_none_and_says_so_in_one_line(tmp_path):
    path = si_fleet(tmp_path, "nokeys")
    t0 = time.monotonic()
    proc = cli("agent", str(path), "--id", "1", check=False, timeout=120)
    elapsed = time.monotonic() - t0
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 1 and len(lines) == 1, proc.stderr
    assert "nokeys.keys" in lines[0] and "dmpc fleet keys" in lines[0] and "insecure = true" in lines[0]
    assert not (tmp_path / "nokeys.keys").exists()  # it did not mint its own
    # Refused by the check of its files, before any session: its one line names the keys, not a handshake timeout.
    assert "timed out" not in proc.stderr and "handshake" not in proc.stderr
    print(f"\nrefused in {elapsed:.1f} s: {lines[0]}")


@slow
def test_fleet_keys_works_for_a_fleet_on_a_lan(tmp_path):
    path = si_fleet(tmp_path, "lan")
    text = path.read_text()
    for k in range(2, 8):
        text = text.replace(f'"127.0.0.{k}:', f'"192.168.7.{k}:')
    path.write_text(text.replace('name = "lan"', 'name = "lan"\ndescription = "robots on a LAN"'))
    proc = cli("fleet", "keys", str(path), timeout=120)  # it refused such a fleet at its first step
    assert "credentials of fleet 'lan'" in proc.stdout
    fleet = load_fleet(path)
    assert fleet.hosts()["0"] == "192.168.7.2" and fleet.secured
    check_credentials(fleet.keys, fleet.hosts(), fleet="lan")  # certificates for the robots' addresses
    again = cli("fleet", "keys", str(path), check=False, timeout=120)
    assert again.returncode == 1 and "already holds" in again.stderr  # never replaced without --overwrite


UP_DAMAGE = [
    ("partial", lambda k, b: ((k / "agent-2.tls.key").unlink(), os.chmod(k / "agent-3.sign.key", 0o644)),
     [("agent 2: ", "agent-2.tls.key is missing"), ("agent 3: ", "agent-3.sign.key is accessible by others")]),
    ("another fleet's", lambda k, b: (shutil.rmtree(k), shutil.copytree(b, k)), [("fleet 'up': ", "fleet 'other'")]),
    ("expired", lambda k, b: _reissue(k, "agent-1", before=NOW - datetime.timedelta(days=9),
                                      after=NOW - datetime.timedelta(days=2)), [("agent 1: ", "expired")]),
    ("swapped", lambda k, b: _swap(k / "agent-0.sign.key", k / "recorder.sign.key"),
     [("agent 0: ", "agent-0.sign.key is not the key"), ("recorder: ", "recorder.sign.key is not the key")]),
]  # fmt: skip


@slow
@pytest.mark.parametrize("damage, said", [d[1:] for d in UP_DAMAGE], ids=[d[0] for d in UP_DAMAGE])
def test_fleet_up_refuses_bad_credentials_names_them_starts_nothing_and_regenerates_nothing(tmp_path, damage, said):
    path = si_fleet(tmp_path, "up")
    other = si_fleet(tmp_path, "other", port=int(load_fleet(path).endpoints["0"].rsplit(":", 1)[1]))
    for fleet in (load_fleet(path), load_fleet(other)):  # what `dmpc fleet keys` does (the command: above)
        create_keys(fleet.keys, fleet.hosts(), fleet=fleet.name)
    keys = tmp_path / "up.keys"
    damage(keys, tmp_path / "other.keys")
    before = {p.name: p.stat().st_mtime_ns for p in keys.iterdir()}
    out = tmp_path / "run"
    t0 = time.monotonic()
    proc = cli("fleet", "up", str(path), "--out", str(out), "--no-progress", check=False, timeout=120)
    elapsed = time.monotonic() - t0
    assert proc.returncode == 1, proc.stdout + proc.stderr
    lines = [line.removeprefix("dmpc: error: ") for line in proc.stderr.splitlines() if line.strip()]
    for member, what in said:
        assert any(line.startswith(member) and what in line for line in lines), (member, what, lines)
    assert len(lines) <= 2 * len(said)  # one line per fault (a damaged file may show two faults)
    assert {p.name: p.stat().st_mtime_ns for p in keys.iterdir()} == before  # nothing regenerated
    assert not (out / "logs").exists() and procs_with(str(path)) == []  # no member started
    print(f"\nrefused in {elapsed:.1f} s: {lines}")
