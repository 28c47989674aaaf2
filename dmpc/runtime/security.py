"""Fleet credentials: per-fleet TLS certificates, message authenticators and Zenoh access control.

:func:`create_keys` (``dmpc fleet keys FILE``) writes, into one directory:

- ``ca.pem`` / ``ca.key``: the fleet's own certificate authority (ECDSA P-256).
  Every member's certificate is signed by it, and every member trusts only it.
  ``ca.key`` is needed only to issue certificates: keep it off the robots;
- ``<cn>.tls.pem`` / ``<cn>.tls.key`` per member (``cn`` is ``agent-<i>``,
  ``leader`` or ``recorder``): its TLS certificate (common name ``cn``, the
  member's host as subject alternative name, server and client use) and key.
  Links are TLS with mutual authentication: a process without a certificate of
  the fleet cannot open a link, so it can neither read nor publish anything;
- ``<cn>.sign.key`` per member: its Ed25519 signing key (public keys in the manifest);
- ``fleet.hmac``: a 256-bit fleet key for HMAC-SHA256 (``auth = "hmac"``);
- ``fleet-keys.json``: the manifest (the fleet's name, its id: the SHA-256 fingerprint of
  ``ca.pem``; members, hosts, certificates, Ed25519 public keys).

The directory is created whole or not at all (written aside, then renamed into
place), with mode ``0700``, private keys with mode ``0600``.  A robot needs
``ca.pem``, the manifest, its own ``.tls.pem``, ``.tls.key`` and ``.sign.key``
(and ``fleet.hmac`` with ``auth = "hmac"``), nothing else.

Before a member opens its session, :func:`check_member` checks its files
(:func:`check_credentials` every member's): present, private keys readable by
their owner only, the manifest of this fleet, ``ca.pem`` the fleet's CA (its
fingerprint is the fleet id), the certificate issued by it for this member and
its host, within its validity dates, each public key the one of its private
key.  Each fault is one line naming the member, the file and what is wrong
(:class:`CredentialError`).

Three layers then protect a fleet:

1. TLS with mutual authentication (Zenoh's ``transport/link/tls``, plain TCP
   refused): :meth:`Credentials.tls_config`;
2. Zenoh access control (:func:`access_control`): a peer may publish only on the
   key expressions of the member named by its certificate (``fleet/3/**`` for
   ``agent-3``); everything else from it is dropped by the receiver;
3. an authenticator on every message (:class:`Ed25519Authenticator`, per member,
   or :class:`HmacAuthenticator`, with the fleet key), over the envelope's
   version, sender, key expression and body, checked by every receiver before
   use.  With Ed25519 a member cannot sign for another even without layer 2;
   with HMAC any key holder can, and layer 2 is what binds a member to its key
   expression.

All cryptography is the ``cryptography`` package's; nothing here is hand-made.
"""

from __future__ import annotations

import datetime
import hashlib
import hmac
import ipaddress
import json
import os
import re
import secrets
import shutil
import stat
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import ParameterError
from ..messages import ENVELOPE_VERSION, Envelope

__all__ = [
    "AUTH",
    "MANIFEST",
    "MAX_DAYS",
    "CredentialError",
    "Credentials",
    "Ed25519Authenticator",
    "HmacAuthenticator",
    "access_control",
    "check_credentials",
    "check_member",
    "create_keys",
    "has_credentials",
    "member_cn",
    "member_files",
]

#: Message authenticators a fleet file may choose (``[security] auth``).
AUTH = ("ed25519", "hmac")
#: File name of the manifest in a keys directory.
MANIFEST = "fleet-keys.json"

_ALG = {"ed25519": "ed25519", "hmac": "hmac-sha256"}
#: Longest validity :func:`create_keys` issues certificates for (days).
MAX_DAYS = 36500
_MEMBER_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")


class CredentialError(ParameterError):
    """A fleet's credentials are missing, partial, of another fleet, expired or not private.

    The message has one line per fault: the member, the file and what is wrong.

    Attributes
    ----------
    faults : list of str
        The faults, one line each.
    """

    def __init__(self, faults: Sequence[str]):
        self.faults = list(faults)
        super().__init__("\n".join(self.faults))


def _crypto() -> Any:
    try:
        import cryptography  # noqa: F401
    except ImportError as exc:  # pragma: no cover - depends on the installed extras
        raise ImportError("fleet security needs the cryptography package: pip install 'dmpc[runtime]'") from exc
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec, ed25519
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    return x509, hashes, serialization, ec, ed25519, ExtendedKeyUsageOID, NameOID


def member_cn(name: str) -> str:
    """Return the certificate common name of a member: ``agent-3`` for ``"3"``, else the name itself."""
    return f"agent-{name}" if name.isdigit() else name


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(path, 0o600)


def _san(host: str, cn: str, x509: Any) -> list[Any]:
    names: list[Any] = [x509.DNSName(cn)]
    try:
        names.append(x509.IPAddress(ipaddress.ip_address(host)))
    except ValueError:
        names.append(x509.DNSName(host))
    if host != "localhost":
        names.append(x509.DNSName("localhost"))
    return names


def create_keys(
    directory: str | Path,
    members: Mapping[str, str],
    *,
    fleet: str = "fleet",
    days: int = 3650,
    overwrite: bool = False,
) -> Path:
    """Create a fleet's credentials (see the module docstring) and return the manifest's path.

    Parameters
    ----------
    directory : path
        Where to write them (created if missing).
    members : mapping of str to str
        ``{member name: host}``: ``"0"``, ``"1"``, ... ``"leader"``, ``"recorder"``,
        each with the host (IP address or name) it listens on.
    fleet : str
        The fleet's name (in the CA's common name and the manifest).
    days : int
        Validity of the certificates, in days (1 to :data:`MAX_DAYS`).
    overwrite : bool
        Replace existing credentials (otherwise refused).

    Raises
    ------
    ParameterError
        If ``directory`` already holds credentials (or any other file: a partial set is never
        completed silently) and ``overwrite`` is false, ``members`` is empty or names a member
        that cannot be a file name, or ``days`` is not an integer in 1..MAX_DAYS.
    """
    if isinstance(days, bool) or not isinstance(days, int) or not 1 <= days <= MAX_DAYS:
        raise ParameterError(f"days (the certificates' validity) must be an integer in 1..{MAX_DAYS}, got {days!r}")
    if not isinstance(members, Mapping) or not members:
        raise ParameterError("members must name at least one member: {name: host}")
    for name, host in members.items():
        if not isinstance(name, str) or not _MEMBER_NAME.fullmatch(name):
            raise ParameterError(f"members: {name!r} is not a member name (letters, digits, '_', '-')")
        if not isinstance(host, str) or not host or any(c.isspace() for c in host):
            raise ParameterError(f"members[{name!r}]: the host must be an address or a name, got {host!r}")
    if not isinstance(fleet, str) or not fleet:
        raise ParameterError(f"fleet must be the fleet's name, got {fleet!r}")
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        held = "already holds fleet credentials" if (out / MANIFEST).exists() else \
            "holds files but no fleet-keys.json (a partial set: never completed silently)"  # fmt: skip
        raise ParameterError(f"directory {out} {held}; pass overwrite=True (--overwrite) to replace them")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.creating-{secrets.token_hex(4)}"
    tmp.mkdir(mode=0o700)
    try:
        _write_keys(tmp, members, fleet, days)
        _install(tmp, out, overwrite)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out / MANIFEST


def _install(tmp: Path, out: Path, overwrite: bool) -> None:
    """Move the finished directory ``tmp`` to ``out`` (replacing it with ``overwrite``); exactly one creator wins."""
    old = None
    if out.exists() and overwrite:
        old = out.parent / f".{out.name}.old-{secrets.token_hex(4)}"
        os.rename(out, old)
    elif out.is_dir() and not any(out.iterdir()):
        out.rmdir()
    try:
        os.rename(tmp, out)  # fails if another creator's directory is there by now
    except OSError as exc:
        if old is not None:
            os.rename(old, out)
        raise ParameterError(f"directory {out} was created by another process meanwhile; use its credentials, or "
                             "pass overwrite=True to replace them") from exc  # fmt: skip
    os.chmod(out, 0o700)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _write_keys(out: Path, members: Mapping[str, str], fleet: str, days: int) -> None:
    x509, hashes, serialization, ec, ed25519, eku, name_oid = _crypto()
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=int(days))
    pem = serialization.Encoding.PEM
    pkcs8, plain = serialization.PrivateFormat.PKCS8, serialization.NoEncryption()

    ca_key = ec.generate_private_key(ec.SECP256R1())
    # A common name holds at most 64 characters: the fleet's whole name is in the manifest.
    ca_name = x509.Name([x509.NameAttribute(name_oid.COMMON_NAME, f"dmpc fleet {fleet}"[:61] + " CA")])
    ca_cert = (
        x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                     content_commitment=False, key_encipherment=False, data_encipherment=False,
                                     key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
        .sign(ca_key, hashes.SHA256())
    )  # fmt: skip
    (out / "ca.pem").write_bytes(ca_cert.public_bytes(pem))
    _write_private(out / "ca.key", ca_key.private_bytes(pem, pkcs8, plain))
    _write_private(out / "fleet.hmac", secrets.token_hex(32).encode())

    manifest: dict[str, Any] = {"version": 2, "fleet": fleet, "fleet_id": ca_cert.fingerprint(hashes.SHA256()).hex(),
                                "created": now.isoformat(), "expires": end.isoformat(), "ca": "ca.pem",
                                "hmac": "fleet.hmac", "members": {}}  # fmt: skip
    for name, host in members.items():
        cn = member_cn(str(name))
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder().subject_name(x509.Name([x509.NameAttribute(name_oid.COMMON_NAME, cn)]))
            .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(end)
            .add_extension(x509.SubjectAlternativeName(_san(str(host), cn, x509)), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([eku.SERVER_AUTH, eku.CLIENT_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256())
        )  # fmt: skip
        (out / f"{cn}.tls.pem").write_bytes(cert.public_bytes(pem))
        _write_private(out / f"{cn}.tls.key", key.private_bytes(pem, pkcs8, plain))
        sign = ed25519.Ed25519PrivateKey.generate()
        _write_private(out / f"{cn}.sign.key", sign.private_bytes(pem, pkcs8, plain))
        raw = sign.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        manifest["members"][str(name)] = {"cn": cn, "host": str(host), "cert": f"{cn}.tls.pem", "ed25519": raw.hex()}
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2))


def has_credentials(directory: str | Path) -> bool:
    """Whether ``directory`` holds anything of a fleet's credentials (a manifest or any file at all).

    ``dmpc fleet up`` creates credentials only where this is false: a partial set is refused, never completed.
    """
    d = Path(directory)
    return d.exists() and (not d.is_dir() or any(d.iterdir()))


def member_files(member: str, auth: str = "ed25519") -> list[str]:
    """Return the files a member needs: ``ca.pem``, the manifest, its certificate and keys (and ``fleet.hmac``)."""
    cn = member_cn(str(member))
    return ["ca.pem", MANIFEST, f"{cn}.tls.pem", f"{cn}.tls.key", f"{cn}.sign.key"] + \
        (["fleet.hmac"] if auth == "hmac" else [])  # fmt: skip


def _who(member: str) -> str:
    return f"agent {member}" if str(member).isdigit() else str(member)


def _private_fault(path: Path) -> str | None:
    """Why a private key file may not be used: not the owner's, or readable or writable by others."""
    st = path.stat()
    if st.st_uid not in (os.geteuid(), 0):
        return f"is owned by user id {st.st_uid}, not by this user ({os.geteuid()})"
    if st.st_mode & 0o077:
        return f"is accessible by others (mode {stat.S_IMODE(st.st_mode):04o}): chmod 600 it"
    return None


def _manifest(directory: Path, fleet: str | None) -> tuple[dict[str, Any] | None, list[str]]:
    """Return the manifest of ``directory`` and the faults of the directory and the manifest."""
    path = directory / MANIFEST
    if directory.exists() and not directory.is_dir():
        return None, [f"{directory} is not a directory (the credentials directory is wanted)"]
    if not directory.is_dir():
        return None, [f"{directory} does not exist (create the credentials with `dmpc fleet keys FILE`)"]
    faults = []
    st = directory.stat()
    if st.st_mode & 0o022:
        faults.append(f"{directory} is writable by others (mode {stat.S_IMODE(st.st_mode):04o}): chmod 700 it")
    if not path.exists():
        return None, [*faults, f"{path} is missing (a partial set of credentials)"]
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(doc, dict) or not isinstance(doc.get("members"), dict) or doc.get("version") not in (1, 2):
            raise ValueError("not a dmpc fleet manifest (version 1 or 2, with members)")
    except (OSError, ValueError) as exc:
        return None, [*faults, f"{path} is not readable ({exc}): torn or corrupted; recreate the credentials"]
    if fleet is not None and doc.get("fleet") != fleet:
        faults.append(f"{path} holds the credentials of fleet {doc.get('fleet')!r}, not of {fleet!r}")
    return doc, faults


def _load_cert(path: Path, x509: Any) -> tuple[Any, str | None]:
    if not path.exists():
        return None, f"{path} is missing"
    try:
        return x509.load_pem_x509_certificate(path.read_bytes()), None
    except (OSError, ValueError) as exc:
        return None, f"{path} is not a PEM certificate ({type(exc).__name__}): torn or corrupted"


def _load_private(path: Path, serialization: Any) -> tuple[Any, str | None]:
    if not path.exists():
        return None, f"{path} is missing"
    why = _private_fault(path)
    if why is not None:
        return None, f"{path} {why}"
    try:
        return serialization.load_pem_private_key(path.read_bytes(), password=None), None
    except (OSError, ValueError, TypeError) as exc:
        return None, f"{path} is not an unencrypted PEM private key ({type(exc).__name__}): torn or corrupted"


def _dates(path: Path, cert: Any, now: datetime.datetime) -> str | None:
    if cert.not_valid_before_utc > now:
        return f"{path} is not valid before {cert.not_valid_before_utc:%Y-%m-%d %H:%M} UTC (a clock set wrong?)"
    if cert.not_valid_after_utc < now:
        return f"{path} expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC: recreate the credentials"
    return None


def _spki(key: Any, serialization: Any) -> bytes:
    return key.public_bytes(serialization.Encoding.DER, serialization.PublicFormat.SubjectPublicKeyInfo)


def _san_has(cert: Any, host: str, x509: Any) -> bool:
    try:
        san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    try:
        return ipaddress.ip_address(host) in san.get_values_for_type(x509.IPAddress)
    except ValueError:
        return host in san.get_values_for_type(x509.DNSName)


def check_member(
    directory: str | Path,
    member: str,
    *,
    fleet: str | None = None,
    host: str | None = None,
    auth: str = "ed25519",
    now: datetime.datetime | None = None,
    manifest: tuple[dict[str, Any] | None, list[str]] | None = None,
) -> list[str]:
    """Return the faults of one member's credentials in ``directory`` (an empty list: usable).

    Checks, for member ``member`` (``"3"``, ``"leader"``, ``"recorder"``): the directory (not
    writable by others) and the manifest (readable, of fleet ``fleet``, listing the member); ``ca.pem``
    (a CA certificate, the one whose fingerprint is the manifest's fleet id, within its dates); the
    member's ``.tls.pem`` (common name ``agent-<i>``/..., issued by that CA, for ``host``, within its
    dates); its ``.tls.key`` and ``.sign.key`` (present, readable by their owner only, and the private
    keys of the certificate's and the manifest's public keys); ``fleet.hmac`` with ``auth="hmac"``.

    Parameters
    ----------
    directory : path
        The credentials directory.
    member : str
        The member's name.
    fleet : str, optional
        The fleet's name the manifest must hold.
    host : str, optional
        The host the member listens on (its certificate's subject alternative names must hold it).
    auth : {"ed25519", "hmac"}
        The message authenticator in use.
    now : datetime, optional
        The time for the validity dates (UTC; now by default).
    manifest : tuple, optional
        The directory's manifest and its faults, already read (what :func:`check_credentials` passes).

    Returns
    -------
    list of str
        One line per fault: ``"agent 2: <path> <what is wrong>"``.
    """
    x509, hashes, serialization, _, ed25519, _, name_oid = _crypto()
    d = Path(directory)
    who = _who(member)
    now = now or datetime.datetime.now(datetime.timezone.utc)
    doc, shared = manifest if manifest is not None else _manifest(d, fleet)
    faults = [f"{who}: {f}" for f in shared] if manifest is None else []
    if doc is None:
        return faults
    entry = doc["members"].get(str(member))
    if not isinstance(entry, dict):
        return [*faults, f"{who}: {d / MANIFEST} has no credentials for it (known: {sorted(doc['members'])})"]
    cn = member_cn(str(member))
    if entry.get("cn") != cn:
        faults.append(f"{who}: {d / MANIFEST} names it {entry.get('cn')!r}, not {cn!r}")
    ca, why = _load_cert(d / str(doc.get("ca", "ca.pem")), x509)
    if why is not None:
        faults.append(f"{who}: {why}")
    else:
        ca_path = d / str(doc.get("ca", "ca.pem"))
        if doc.get("version", 1) >= 2 and ca.fingerprint(hashes.SHA256()).hex() != doc.get("fleet_id"):
            faults.append(f"{who}: {ca_path} is not this fleet's CA (its fingerprint is not the manifest's fleet id)")
        why = _dates(ca_path, ca, now)
        if why:
            faults.append(f"{who}: {why}")
    cert_path = d / f"{cn}.tls.pem"
    cert, why = _load_cert(cert_path, x509)
    if why is not None:
        faults.append(f"{who}: {why}")
    else:
        names = [a.value for a in cert.subject.get_attributes_for_oid(name_oid.COMMON_NAME)]
        if names != [cn]:
            faults.append(f"{who}: {cert_path} is issued to {names}, not to {cn!r} (swapped files?)")
        if ca is not None:
            try:
                cert.verify_directly_issued_by(ca)
            except Exception:
                faults.append(f"{who}: {cert_path} is not issued by this fleet's CA ({d / 'ca.pem'})")
        why = _dates(cert_path, cert, now)
        if why:
            faults.append(f"{who}: {why}")
        if host is not None and not _san_has(cert, host, x509):
            faults.append(f"{who}: {cert_path} is not issued for host {host!r} (recreate the credentials after "
                          "moving a member to another host)")  # fmt: skip
    key_path = d / f"{cn}.tls.key"
    key, why = _load_private(key_path, serialization)
    if why is not None:
        faults.append(f"{who}: {why}")
    elif cert is not None and _spki(key.public_key(), serialization) != _spki(cert.public_key(), serialization):
        faults.append(f"{who}: {key_path} is not the private key of {cert_path} (swapped files?)")
    sign_path = d / f"{cn}.sign.key"
    sign, why = _load_private(sign_path, serialization)
    if why is not None:
        faults.append(f"{who}: {why}")
    elif not isinstance(sign, ed25519.Ed25519PrivateKey):
        faults.append(f"{who}: {sign_path} is not an Ed25519 key")
    else:
        raw = sign.public_key().public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
        if raw.hex() != entry.get("ed25519"):
            faults.append(f"{who}: {sign_path} is not the key of the manifest's public key for it (swapped files?)")
    for name, m in doc["members"].items():
        value = m.get("ed25519") if isinstance(m, dict) else None
        if not isinstance(value, str) or not re.fullmatch(r"[0-9a-f]{64}", value):
            faults.append(f"{who}: {d / MANIFEST}: the public key of {_who(name)} is not 32 hex bytes")
    if auth == "hmac":
        path = d / str(doc.get("hmac", "fleet.hmac"))
        why = None if path.is_file() else "is missing" if not path.exists() else "is not a file"
        why = why or _private_fault(path)
        try:
            key = path.read_text(errors="replace").strip() if why is None else ""
        except OSError as exc:
            why = f"cannot be read ({exc.strerror})"
        if why is None and not re.fullmatch(r"[0-9a-f]{64}", key):
            why = "is not a 256-bit hex key (torn or corrupted)"
        if why:
            faults.append(f"{who}: {path} {why}")
    ca_key = d / "ca.key"
    if ca_key.exists():
        why = _private_fault(ca_key)
        if why:
            faults.append(f"{who}: {ca_key} {why}")
    return faults


def check_credentials(
    directory: str | Path, members: Mapping[str, str | None], *, fleet: str | None = None, auth: str = "ed25519"
) -> None:
    """Check the credentials of every member of ``members`` (``{name: host}``) in ``directory``.

    Raises
    ------
    CredentialError
        With one line per fault (:func:`check_member`); a fault of the directory or the manifest is named once.
    """
    d = Path(directory)
    manifest = _manifest(d, fleet)
    label = f"fleet {fleet!r}" if fleet else "fleet"
    faults = [f"{label}: {f}" for f in manifest[1]]
    if manifest[0] is not None:
        for name, host in members.items():
            faults += check_member(d, name, fleet=fleet, host=host, auth=auth, manifest=manifest)
    if faults:
        raise CredentialError(faults)


def access_control(names: Sequence[str]) -> dict[str, Any]:
    """Return Zenoh's ``access_control`` section for a fleet of members ``names``.

    Default deny.  A peer authenticated by the certificate of member ``x`` may
    publish (``put``) only on ``fleet/x/**``; every member may declare
    subscribers on ``fleet/**``, and this node may deliver ``fleet/**`` to them.
    A peer with no certificate of the fleet cannot open a link in the first place.
    """
    rules: list[dict[str, Any]] = [
        {"id": "subscribe", "permission": "allow", "flows": ["ingress", "egress"], "messages": ["declare_subscriber"],
         "key_exprs": ["fleet/**"]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": ["put"], "key_exprs": ["fleet/**"]},
    ]  # fmt: skip
    subjects = [{"id": f"member-{n}", "cert_common_names": [member_cn(n)]} for n in names]
    policies = [{"rules": ["subscribe", "deliver"], "subjects": [s["id"] for s in subjects]}]
    for n in names:
        rules.append({"id": f"publish-{n}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": [f"fleet/{n}/**"]})  # fmt: skip
        policies.append({"rules": [f"publish-{n}"], "subjects": [f"member-{n}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


class Ed25519Authenticator:
    """Signs with this member's Ed25519 key; verifies with the sender's public key from the manifest.

    Parameters
    ----------
    private_key : cryptography Ed25519PrivateKey or None
        This member's signing key (``None``: verify only).
    public_keys : mapping of str to bytes
        ``{member name: raw 32-byte public key}``.
    """

    alg = "ed25519"

    def __init__(self, private_key: Any, public_keys: Mapping[str, bytes]):
        _, _, _, _, ed25519, _, _ = _crypto()
        self._key = private_key
        self._public = {n: ed25519.Ed25519PublicKey.from_public_bytes(k) for n, k in public_keys.items()}

    def seal(self, sender: str, key: str, body: bytes, run: str = "") -> bytes:
        """Return the signed envelope of ``body`` (in run ``run``)."""
        if self._key is None:
            raise ParameterError("this authenticator has no signing key (verify only)")
        env = Envelope(ENVELOPE_VERSION, sender, key, body, self.alg, run=run)
        return Envelope(env.version, sender, key, body, self.alg, self._key.sign(env.signed_bytes()), run).to_bytes()

    def verify(self, envelope: Envelope) -> bool:
        """Whether ``envelope`` is signed by its sender's key."""
        from cryptography.exceptions import InvalidSignature

        public = self._public.get(envelope.sender)
        if envelope.alg != self.alg or public is None:
            return False
        try:
            public.verify(envelope.tag, envelope.signed_bytes())
        except InvalidSignature:
            return False
        return True


class HmacAuthenticator:
    """HMAC-SHA256 over the envelope with the fleet key (every key holder can tag for any member).

    Parameters
    ----------
    key : bytes
        The fleet key (32 bytes).
    """

    alg = "hmac-sha256"

    def __init__(self, key: bytes):
        if len(key) < 16:
            raise ParameterError(f"the fleet HMAC key must have at least 16 bytes, got {len(key)}")
        self._key = bytes(key)

    def _tag(self, env: Envelope) -> bytes:
        return hmac.new(self._key, env.signed_bytes(), hashlib.sha256).digest()

    def seal(self, sender: str, key: str, body: bytes, run: str = "") -> bytes:
        """Return the tagged envelope of ``body`` (in run ``run``)."""
        env = Envelope(ENVELOPE_VERSION, sender, key, body, self.alg, run=run)
        return Envelope(env.version, sender, key, body, self.alg, self._tag(env), run).to_bytes()

    def verify(self, envelope: Envelope) -> bool:
        """Whether ``envelope``'s tag is the fleet key's (compared in constant time)."""
        return envelope.alg == self.alg and hmac.compare_digest(envelope.tag, self._tag(envelope))


class Credentials:
    """One member's view of a fleet's credentials directory.

    Parameters
    ----------
    directory : path
        The directory written by :func:`create_keys`.
    member : str
        This member's name (``"3"``, ``"leader"``, ``"recorder"``).

    Raises
    ------
    CredentialError
        If the directory holds no readable manifest, or the manifest does not know ``member``
        (:meth:`check` checks the member's files in full).
    """

    def __init__(self, directory: str | Path, member: str):
        self.directory = Path(directory)
        self.member = str(member)
        doc, faults = _manifest(self.directory, None)
        if doc is None:
            raise CredentialError([f"{_who(self.member)}: {f}" for f in faults])
        self.manifest = doc
        if self.member not in self.manifest["members"] or not isinstance(self.manifest["members"][self.member], dict):
            known = sorted(self.manifest["members"])
            raise CredentialError([f"{_who(self.member)}: {self.directory / MANIFEST} has no credentials for it "
                                   f"(known: {known}); recreate them with `dmpc fleet keys`"])  # fmt: skip
        self.cn = member_cn(self.member)

    def check(self, *, fleet: str | None = None, host: str | None = None, auth: str = "ed25519") -> None:
        """Check this member's files (:func:`check_member`).

        Raises
        ------
        CredentialError
            One line per fault.
        """
        faults = check_member(self.directory, self.member, fleet=fleet, host=host, auth=auth)
        if faults:
            raise CredentialError(faults)

    @property
    def names(self) -> list[str]:
        """Every member name with credentials."""
        return list(self.manifest["members"])

    def tls_config(self) -> dict[str, Any]:
        """Return Zenoh's ``transport/link/tls`` section: this member's certificate, the fleet CA, mutual TLS."""
        d = self.directory.resolve()
        cert, key = str(d / f"{self.cn}.tls.pem"), str(d / f"{self.cn}.tls.key")
        return {"root_ca_certificate": str(d / self.manifest["ca"]), "listen_private_key": key,
                "listen_certificate": cert, "connect_private_key": key, "connect_certificate": cert,
                "enable_mtls": True, "verify_name_on_connect": True}  # fmt: skip

    def authenticator(self, auth: str = "ed25519") -> Ed25519Authenticator | HmacAuthenticator:
        """Return this member's message authenticator (``"ed25519"`` or ``"hmac"``)."""
        if auth not in AUTH:
            raise ParameterError(f"auth must be one of {AUTH}, got {auth!r}")
        path = self.directory / (
            str(self.manifest.get("hmac", "fleet.hmac")) if auth == "hmac" else f"{self.cn}.sign.key"
        )
        try:
            if auth == "hmac":
                return HmacAuthenticator(bytes.fromhex(path.read_text().strip()))
            _, _, serialization, _, _, _, _ = _crypto()
            key = serialization.load_pem_private_key(path.read_bytes(), password=None)
            public = {n: bytes.fromhex(m["ed25519"]) for n, m in self.manifest["members"].items()}
            return Ed25519Authenticator(key, public)
        except (OSError, ValueError, TypeError, KeyError) as exc:
            raise CredentialError([f"{_who(self.member)}: {path} (or the manifest's public keys) cannot be used: "
                                   f"{exc}"]) from exc  # fmt: skip

    def access_control(self) -> dict[str, Any]:
        """Return :func:`access_control` for every member of the manifest."""
        return access_control(self.names)
