"""What is checked before a fleet (or one member) starts: its endpoints and its credentials.

Each fault is one line that names the member, the endpoint or the file, and what is wrong, within
a second or two of the command, not after a handshake timeout:

- :func:`check_endpoints`: every endpoint this machine is to listen on is free
  (:class:`~dmpc.transports.zenoh.EndpointInUseError`: another run of the same fleet, say);
- :func:`prepare_credentials`: a secured fleet's credentials exist and are usable
  (:func:`~dmpc.runtime.security.check_credentials`); ``dmpc fleet up`` creates them when there are
  none at all (:func:`~dmpc.runtime.security.create_keys`), never to complete a partial set;
- :func:`insecure_warning`: the line every command prints at start for an ``insecure = true`` fleet.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import TYPE_CHECKING

from ..errors import ParameterError
from ..transports.zenoh import (
    EndpointInUseError,
    check_endpoint_free,
    describe_member,
    member_from_name,
    split_endpoint,
)
from .security import MANIFEST, CredentialError, check_credentials, create_keys, has_credentials

if TYPE_CHECKING:
    from .fleetfile import Fleet

__all__ = ["MOVE_HINT", "check_endpoints", "insecure_warning", "prepare_credentials", "warn_insecure"]

#: How to move endpoints without editing the fleet file.
MOVE_HINT = "move it with --port-base PORT (every member) or --endpoint NAME=HOST:PORT (one member)"


def check_endpoints(fleet: Fleet, members: Iterable[str] | None = None) -> None:
    """Check that this machine can listen on the endpoints of ``members`` (every member by default).

    Raises
    ------
    EndpointInUseError
        One line per endpoint that is taken or not an address of this machine.
    """
    names = list(fleet.endpoints) if members is None else list(members)
    faults = []
    for name in names:
        try:
            check_endpoint_free(fleet.endpoints[name], describe_member(member_from_name(name)))  # type: ignore[arg-type]
        except EndpointInUseError as exc:
            faults.append(str(exc))
    if faults:
        taken = any("already in use" in f for f in faults)
        hint = f"another run of fleet {fleet.name!r}? {MOVE_HINT}" if taken else MOVE_HINT
        if len(faults) == 1:  # one member: one line
            raise EndpointInUseError(f"{faults[0]}; {hint}")
        raise EndpointInUseError("\n".join(faults) + f"\n({hint})")


def prepare_credentials(fleet: Fleet, members: Iterable[str] | None = None, *, create: bool = False) -> bool:
    """Make sure a secured fleet's members have usable credentials; return whether they were created now.

    Parameters
    ----------
    fleet : Fleet
        The fleet (``fleet.keys`` is the credentials directory).
    members : iterable of str, optional
        The members to check (every member by default).
    create : bool
        Create the whole set when the directory holds nothing at all (what ``dmpc fleet up`` does).

    Raises
    ------
    CredentialError
        One line per fault: the member, the file, what is wrong (a missing or partial set is never
        completed silently: with ``create``, only an empty or missing directory is filled).
    """
    if not fleet.secured:
        return False
    created = False
    if not has_credentials(fleet.keys):
        if not create:
            raise CredentialError([
                f"fleet {fleet.name!r} has no credentials in {fleet.keys}: create them with `dmpc fleet keys "
                f"{fleet.path}` (or run `dmpc fleet up`, which does) and copy each robot its files; or set "
                "insecure = true in the fleet file"
            ])  # fmt: skip
        try:
            create_keys(fleet.keys, fleet.hosts(), fleet=fleet.name)
            created = True
        except ParameterError:
            if not (fleet.keys / MANIFEST).exists():
                raise  # else another launch created them a moment ago: check those
    names = list(fleet.endpoints) if members is None else list(members)
    check_credentials(fleet.keys, {n: split_endpoint(fleet.endpoints[n])[0] for n in names}, fleet=fleet.name,
                      auth=fleet.auth)  # fmt: skip
    return created


def insecure_warning(fleet: Fleet) -> str | None:
    """Return the warning line of an ``insecure = true`` fleet (``None`` for a secured one)."""
    if fleet.secured:
        return None
    return (f"warning: fleet {fleet.name!r} runs INSECURE (insecure = true): no TLS, no access control, no message "
            "authenticator; anyone who can reach its endpoints can read and steer it")  # fmt: skip


def warn_insecure(fleet: Fleet) -> None:
    """Print :func:`insecure_warning` on standard error (nothing for a secured fleet)."""
    line = insecure_warning(fleet)
    if line:
        print(line, file=sys.stderr, flush=True)
