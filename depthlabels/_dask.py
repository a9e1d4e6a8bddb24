"""A Dask distributed client that fails fast: a bad or unreachable scheduler address is a
:class:`~depthlabels.errors.ConfigError` within seconds.

``distributed.Client(address)`` retries a refused connection until its timeout (30 s by
default), raises a bare ValueError for a malformed address, and leaves a half-made client
whose ``__del__`` waits again and prints a traceback. :func:`check_scheduler_address` checks
the address and, for TCP / TLS, that something listens there; :func:`connect_client` does that
before making the client.
"""

from __future__ import annotations

import socket
from typing import Any

from .errors import ConfigError, MissingExtraError

__all__ = ["CONNECT_TIMEOUT_S", "check_scheduler_address", "connect_client"]

#: Seconds to wait for the scheduler's port, then for the client's handshake.
CONNECT_TIMEOUT_S = 5.0


def check_scheduler_address(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> str:
    """Check a scheduler address without making a client; returns it stripped.

    The address must parse (``tcp://host:port``, ``host:port`` meaning TCP, ``tls://host:port``,
    or another scheme distributed knows: ``inproc://...``, ``ucx://...``) and, for TCP / TLS, its
    port must accept a connection within ``timeout_s`` seconds. Cheap enough to run before any
    work, so that a typo fails first.

    Raises
    ------
    ConfigError
        A malformed address, an unknown scheme, a port outside 1-65535, a host that does not
        resolve, or nothing listening (the message names the address).
    MissingExtraError
        ``distributed`` is not installed (the ``dask`` extra).
    """
    try:
        from distributed.comm.addressing import parse_address, parse_host_port
        from distributed.comm.registry import get_backend
    except ImportError:
        raise MissingExtraError("dask", "distributed", "precompute with a Dask scheduler") from None

    text = str(address).strip()
    where = f"dask_scheduler {address!r}"
    try:
        scheme, location = parse_address(text)
        get_backend(scheme)
        host, port = parse_host_port(location) if scheme in ("tcp", "tls") else (None, None)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: not a scheduler address such as tcp://host:8786 ({exc})") from None
    if port is not None:
        if not 1 <= int(port) <= 65535:
            raise ConfigError(f"{where}: port {port} is outside 1-65535")
        try:
            socket.create_connection((host, int(port)), timeout=timeout_s).close()
        except OSError as exc:
            reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
            raise ConfigError(f"{where}: cannot connect to {host}:{port} ({reason}); is the scheduler "
                              "running there?") from None
    return text


def connect_client(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` connected to the scheduler at ``address`` (not made the default).

    Parameters
    ----------
    address : str
        As :func:`check_scheduler_address` takes it (checked first).
    timeout_s : float
        Seconds to wait for the scheduler's port to accept a connection, then again for the
        client's handshake.

    Raises
    ------
    ConfigError
        As :func:`check_scheduler_address`, or no Dask handshake within ``timeout_s``.
    MissingExtraError
        ``distributed`` is not installed (the ``dask`` extra).
    """
    text = check_scheduler_address(address, timeout_s)
    from distributed import Client

    try:
        return Client(text, set_as_default=False, timeout=f"{timeout_s}s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError(f"dask_scheduler {address!r}: no Dask scheduler answered within {timeout_s:g} s "
                          f"({exc})") from None
