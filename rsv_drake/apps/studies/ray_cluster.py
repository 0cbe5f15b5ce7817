"""Joining a running Ray cluster: its address, and token authentication as Ray's own clients do it.

What Ray 2.60 does (``ray/_private/authentication/authentication_token_setup.py``,
``ray/scripts/scripts.py``, ``ray/_private/worker.py``):

- ``ray start --head`` with ``RAY_AUTH_MODE`` unset turns token authentication on when that
  machine has a token (and logs "Token authentication is enabled for this Ray cluster"), off
  otherwise (with a warning); ``RAY_AUTH_MODE=token`` or ``disabled`` decides instead. A
  private local Ray (``ray.init()`` without an address, as ``--executor ray`` without
  ``--address`` starts) turns it on and writes a new token to ``~/.ray/auth_token`` if there is
  none, so after one local Ray run every ``ray start --head`` on that machine asks for it.
- Ray looks for the token, first found wins: ``RAY_AUTH_TOKEN`` (the token itself),
  ``RAY_AUTH_TOKEN_PATH`` (a file; missing or empty is an error), ``~/.ray/auth_token``.
  ``ray get-auth-token`` prints it, ``--generate`` writes a new one.
- A driver given an explicit address (``ray.init(address="host:port")``) sends the token only
  when its own environment has ``RAY_AUTH_MODE=token``; ``ray start --address`` (a worker node)
  likewise. Without it the cluster answers ``Unauthenticated`` and ``ray.init`` retries for about
  25 s before a ``ConnectionError``.

:func:`prepare_authentication` asks the cluster's GCS first (one short RPC with Ray's own GCS
client), so that a missing or wrong token is one line naming the variable or file to set, and an
address that does not answer another (:func:`check_reachable`). With ``RAY_AUTH_MODE`` unset it
connects the way the cluster asks: with the token when the cluster requires one (the same
switch Ray makes for a local cluster it finds by itself), without otherwise; a set
``RAY_AUTH_MODE`` is honoured as Ray honours it.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from rsv_drake.errors import RsvError

AUTH_MODE_ENV = "RAY_AUTH_MODE"
TOKEN_ENV = "RAY_AUTH_TOKEN"
TOKEN_PATH_ENV = "RAY_AUTH_TOKEN_PATH"
TOKEN_HELP = "`ray get-auth-token` on the head node prints it"


def default_token_path() -> Path:
    """Ray's default token file, ``~/.ray/auth_token``."""
    return Path.home() / ".ray" / "auth_token"


def token_source() -> str:
    """Where Ray takes the token from, in Ray's order (the first set wins), as words."""
    if os.environ.get(TOKEN_ENV):
        return f"{TOKEN_ENV} (Ray reads it before any token file)"
    if os.environ.get(TOKEN_PATH_ENV):
        return f"{TOKEN_PATH_ENV}={os.environ[TOKEN_PATH_ENV]}"
    return str(default_token_path())


def _replace_token() -> str:
    """The fix for a refused token, where it came from, as words."""
    if os.environ.get(TOKEN_ENV):
        return f"set {TOKEN_ENV} to the head node's token, or unset it to use a token file"
    path = os.environ.get(TOKEN_PATH_ENV) or default_token_path()
    return f"write the head node's token to {path}"


def where_to_put_token() -> str:
    """The fix for a missing token, as words."""
    return (
        f"copy the head node's token to {default_token_path()} ({TOKEN_HELP}), or set "
        f"{TOKEN_ENV} to it, or {TOKEN_PATH_ENV} to a file holding it"
    )


def token_available() -> bool:
    """Whether Ray finds a token on this machine (:func:`token_source`).

    Raises:
        RsvError: ``RAY_AUTH_TOKEN_PATH`` names a file that is missing or empty (Ray refuses it
            rather than fall back to the default file).
    """
    from ray._raylet import AuthenticationTokenLoader
    from ray.exceptions import AuthenticationError

    loader = AuthenticationTokenLoader.instance()
    loader.reset_cache()  # the environment may have changed since Ray last looked
    try:
        return bool(loader.has_token(ignore_auth_mode=True))
    except AuthenticationError:
        raise RsvError(
            f"{TOKEN_PATH_ENV}={os.environ.get(TOKEN_PATH_ENV)} names no readable token file "
            f"(missing or empty): point it at the file holding the cluster's token, or unset it "
            f"to use {default_token_path()}"
        ) from None


def check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """One line now, instead of Ray's retries, when ``host:port`` (or ``ray://host:port``) does
    not answer."""
    host, port = split_address(address)
    try:
        socket.create_connection((host, port), timeout=timeout_s).close()
    except OSError as exc:
        raise RsvError(
            f"cannot reach the Ray cluster at {address!r} ({exc.strerror or exc}): start it there "
            "with `ray start --head`, or leave out --address for a private local Ray"
        ) from None


def split_address(address: str) -> tuple[str, int]:
    """(host, port) of ``host:port`` or ``ray://host:port``; a one-line error otherwise."""
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise RsvError(
            f"--address {address!r} is not a Ray address: use host:port, ray://host:port or auto"
        )
    return host.strip("[]"), int(port)


def resolve_auto() -> str:
    """The ``host:port`` that Ray's ``auto`` stands for (``RAY_ADDRESS``, else the cluster
    ``ray start`` last started on this machine, else any running on it)."""
    from ray._private.services import canonicalize_bootstrap_address

    try:
        with _stderr_to_file():  # Ray's C++ note on how it found this machine's IP address
            address = canonicalize_bootstrap_address("auto")
    except (ConnectionError, ValueError) as exc:
        raise RsvError(
            f"--address auto found no Ray cluster on this machine ({exc}): start one with "
            "`ray start --head`, or give --address host:port"
        ) from None
    if not address:  # pragma: no cover - Ray returns None only for "local" or no address
        raise RsvError("--address auto found no Ray cluster: give --address host:port")
    return address


def _auth_mode_env() -> str | None:
    """``RAY_AUTH_MODE`` as Ray reads it: ``token`` (any case), anything else set is disabled."""
    value = os.environ.get(AUTH_MODE_ENV)
    if value is None:
        return None
    return "token" if value.lower() == "token" else "disabled"


def _use_token_mode() -> None:
    # what Ray does itself before it joins a local cluster that has a token
    # (authentication_token_setup._enable_token_auth): the mode is read from the environment
    # into Ray's cached config, which is then refreshed
    from ray._raylet import Config

    os.environ[AUTH_MODE_ENV] = "token"
    Config.initialize("")


@contextlib.contextmanager
def _stderr_to_file() -> Iterator[None]:
    """Ray's C++ client logs each refused or unanswered try on the process's stderr (file
    descriptor 2); keep those lines out of the one-line error this module makes of them."""
    sys.stderr.flush()  # what Python wrote before stays where it was going
    with tempfile.TemporaryFile(mode="w+b") as log:
        saved = os.dup(2)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)


def _ask_gcs(address: str, timeout_s: float) -> str:
    """Fetch the cluster id with Ray's GCS client in this process's current mode.

    Returns ``ok``, ``unauthenticated`` or ``unanswered: <Ray's reason>``.
    """
    from ray._raylet import InnerGcsClient
    from ray.exceptions import AuthenticationError

    with _stderr_to_file():
        try:
            InnerGcsClient.standalone(address, None, int(timeout_s * 1000))
        except AuthenticationError:
            return "unauthenticated"
        except Exception as exc:  # noqa: BLE001 - Ray's RpcError and its kin: no GCS answered
            return f"unanswered: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
    return "ok"


def prepare_authentication(address: str, timeout_s: float = 10.0) -> str:
    """Make this process authenticate to the Ray cluster at ``address`` (``host:port`` of its
    GCS) the way the cluster asks, before ``ray.init`` joins it (module docstring).

    Returns:
        ``token`` or ``disabled``: the mode this process now uses.

    Raises:
        RsvError: one line naming the problem and the fix: a token the cluster needs and this
            machine lacks, a token the cluster refuses (and where it came from),
            ``RAY_AUTH_MODE=disabled`` against a cluster that requires a token, or no Ray
            cluster answering at the address.
    """
    mode = _auth_mode_env()
    if mode == "token":
        if not token_available():
            raise RsvError(
                f"{AUTH_MODE_ENV}=token but this machine has no Ray token: {where_to_put_token()}"
            )
        answer = _ask_gcs(address, timeout_s)
        if answer == "unauthenticated":
            raise _wrong_token(address)
        _check_answered(address, answer)
        return "token"

    answer = _ask_gcs(address, timeout_s)
    _check_answered(address, answer)
    if answer == "ok":
        return "disabled"
    # the cluster requires a token
    if mode == "disabled":
        raise RsvError(
            f"the Ray cluster at {address} requires token authentication but "
            f"{AUTH_MODE_ENV}={os.environ[AUTH_MODE_ENV]} here: unset {AUTH_MODE_ENV} or set it "
            f"to token, with the head node's token in {default_token_path()}, {TOKEN_ENV} or "
            f"{TOKEN_PATH_ENV} ({TOKEN_HELP})"
        )
    if not token_available():
        raise RsvError(
            f"the Ray cluster at {address} requires token authentication and this machine has "
            f"no Ray token: {where_to_put_token()}"
        )
    _use_token_mode()
    answer = _ask_gcs(address, timeout_s)
    if answer == "unauthenticated":
        raise _wrong_token(address)
    _check_answered(address, answer)
    return "token"


def _wrong_token(address: str) -> RsvError:
    return RsvError(
        f"the Ray cluster at {address} refused the token from {token_source()}, not the token "
        f"it was started with: {_replace_token()} ({TOKEN_HELP})"
    )


def _check_answered(address: str, answer: str) -> None:
    if answer.startswith("unanswered"):
        reason = answer.partition(": ")[2]
        raise RsvError(
            f"no Ray cluster answers at {address} ({reason}): give the head node's address and "
            "its --port (`ray start --head` prints it; default 6379)"
        )
