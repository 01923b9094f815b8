"""Connecting a campaign to a Dask scheduler, safely.

A Dask scheduler runs whatever it is sent, and what it sends back is unpickled: **only connect
to a scheduler you trust** (your own cluster, on a network you control). Across an untrusted
network use ``tls://`` with certificates (:func:`security`): the scheduler and the client then
authenticate each other with your certificate authority and the traffic is encrypted.

Before ``distributed.Client`` is created, :func:`check_scheduler` opens a connection of its own
and reads the scheduler's greeting (a Dask server sends its handshake first: an 8-byte frame
length, then a small message). Anything else — a web server, an SSH daemon, a closed port, a
TLS certificate the authority did not sign — is refused with one line, instead of the client
trying to allocate what the garbage says (a ``MemoryError`` after asking for exabytes).
"""

from __future__ import annotations

import socket
import ssl
import struct
from pathlib import Path

__all__ = ["MAX_GREETING_BYTES", "check_scheduler", "connect", "security"]

#: Largest plausible handshake of a Dask server (it is a few hundred bytes).
MAX_GREETING_BYTES = 1 << 20
#: Seconds to wait for the connection and the greeting.
TIMEOUT_S = 10.0
_DEFAULT_PORT = 8786


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ValueError("--dask-scheduler needs dask.distributed: install "
                         "gpatlas[cluster]") from None
    return distributed


def security(ca_file=None, cert_file=None, key_file=None):
    """A ``distributed.Security`` for a ``tls://`` scheduler, or None without certificates.

    Parameters
    ----------
    ca_file : path, optional
        The certificate authority that signed the scheduler's certificate.
    cert_file, key_file : path, optional
        This client's certificate and private key (the key may be inside ``cert_file``).
    """
    if ca_file is None and cert_file is None and key_file is None:
        return None
    for name, path in (("--dask-tls-ca", ca_file), ("--dask-tls-cert", cert_file),
                       ("--dask-tls-key", key_file)):
        if path is not None and not Path(path).is_file():
            raise ValueError(f"{name} {path}: no such file")
    if ca_file is None or cert_file is None:
        raise ValueError("a tls:// scheduler needs --dask-tls-ca and --dask-tls-cert "
                         "(and --dask-tls-key unless the key is in the certificate file)")
    _distributed()
    from distributed.security import Security

    return Security(tls_ca_file=str(ca_file), tls_client_cert=str(cert_file),
                    tls_client_key=None if key_file is None else str(key_file),
                    require_encryption=True)


def _host_port(address: str) -> tuple[str, str, int]:
    scheme, sep, rest = address.partition("://")
    if not sep:
        scheme, rest = "tcp", address
    if scheme not in ("tcp", "tls"):
        raise ValueError(f"Dask scheduler {address!r}: protocol {scheme!r} is not supported "
                         "(give tcp://HOST:PORT or tls://HOST:PORT)")
    host, _, port = rest.rstrip("/").rpartition(":")
    if not host:
        host, port = rest.rstrip("/"), str(_DEFAULT_PORT)
    try:
        return scheme, host.strip("[]"), int(port)
    except ValueError:
        raise ValueError(f"Dask scheduler {address!r}: port {port!r} is not a number") from None


def check_scheduler(address: str, security=None, timeout: float = TIMEOUT_S) -> None:
    """Refuse (one-line ``ValueError``) an address that does not greet like a Dask server.

    Parameters
    ----------
    address : str
        ``tcp://HOST:PORT``, ``tls://HOST:PORT`` or ``HOST:PORT``.
    security : distributed.Security, optional
        Required for ``tls://`` (:func:`security`).
    timeout : float
        Seconds for the connection and the greeting.
    """
    scheme, host, port = _host_port(address)
    if scheme == "tls" and security is None:
        raise ValueError(f"Dask scheduler {address!r}: tls:// needs certificates "
                         "(--dask-tls-ca, --dask-tls-cert, --dask-tls-key)")
    try:
        raw = socket.create_connection((host, port), timeout=timeout)
    except OSError as err:
        raise ValueError(f"cannot connect to the Dask scheduler {address!r} "
                         f"({err.strerror or err})") from None
    try:
        sock = raw
        if scheme == "tls":
            context = security.get_connection_args("client")["ssl_context"]
            try:
                sock = context.wrap_socket(raw, server_hostname=host)
            except (ssl.SSLError, OSError) as err:
                raise ValueError(f"Dask scheduler {address!r}: TLS handshake failed "
                                 f"({getattr(err, 'reason', None) or err})") from None
        greeting = _read_greeting(sock, address)
    finally:
        raw.close()
    if not greeting:
        raise ValueError(f"{address!r} is not a Dask scheduler (empty greeting)")


def _read_greeting(sock, address: str) -> bytes:
    try:
        head = _read_exactly(sock, 8)
        (n,) = struct.unpack("<Q", head)
        if not 0 < n <= MAX_GREETING_BYTES:
            raise ValueError(f"{address!r} is not a Dask scheduler (it answered "
                             f"{head!r}..., not the Dask protocol)")
        return _read_exactly(sock, n)
    except TimeoutError:
        raise ValueError(f"{address!r} is not a Dask scheduler (no greeting within "
                         f"{sock.gettimeout():g} s)") from None
    except (ConnectionError, ssl.SSLError, OSError) as err:
        raise ValueError(f"{address!r} is not a Dask scheduler (the connection failed: "
                         f"{err})") from None


def _read_exactly(sock, n: int) -> bytes:
    data = bytearray()
    while len(data) < n:
        chunk = sock.recv(min(n - len(data), 65536))
        if not chunk:
            raise ConnectionError(f"closed after {len(data)} of {n} bytes")
        data += chunk
    return bytes(data)


def connect(address: str, security=None, timeout: float = TIMEOUT_S):
    """A ``distributed.Client`` of the scheduler at ``address``, after :func:`check_scheduler`
    (one-line ``ValueError`` if it is not a reachable Dask scheduler)."""
    distributed = _distributed()
    check_scheduler(address, security, timeout)
    try:
        return distributed.Client(address, security=security, timeout=timeout)
    except (OSError, TimeoutError) as err:
        raise ValueError(f"cannot connect to the Dask scheduler {address!r} ({err})") from None
