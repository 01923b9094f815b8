"""A campaign connects only to what greets like a Dask scheduler; tls:// with certificates."""

from __future__ import annotations

import shutil
import socket
import ssl
import subprocess
import threading

import pytest
from typer.testing import CliRunner

from gpatlas.cli import app
from gpatlas.eval.cluster import check_scheduler, connect, security

distributed = pytest.importorskip("distributed")


class Server:
    """A plain TCP server on localhost that answers every connection with ``reply`` (or
    nothing), optionally over TLS."""

    def __init__(self, reply: bytes | None, context: ssl.SSLContext | None = None):
        self.reply, self.context = reply, context
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            try:
                if self.context is not None:
                    conn = self.context.wrap_socket(conn, server_side=True)
                if self.reply is not None:
                    conn.sendall(self.reply)
                conn.recv(1)
            except (OSError, ssl.SSLError):
                pass
            finally:
                conn.close()

    def close(self):
        self.sock.close()


@pytest.fixture
def garbage():
    server = Server(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
    yield server
    server.close()


def test_a_server_speaking_garbage_is_refused_in_one_line(garbage):
    with pytest.raises(ValueError, match=r"is not a Dask scheduler \(it answered b'HTTP/1\.1'"):
        check_scheduler(f"tcp://127.0.0.1:{garbage.port}")


def test_a_silent_server_and_a_closed_port_are_refused():
    silent = Server(None)
    try:
        with pytest.raises(ValueError, match=r"no greeting within 0\.5 s"):
            check_scheduler(f"127.0.0.1:{silent.port}", timeout=0.5)
    finally:
        silent.close()
    unused = socket.create_server(("127.0.0.1", 0))
    port = unused.getsockname()[1]
    unused.close()  # nothing listens there now
    with pytest.raises(ValueError, match="cannot connect to the Dask scheduler"):
        check_scheduler(f"tcp://127.0.0.1:{port}", timeout=0.5)


def test_benchmark_refuses_a_non_dask_endpoint_with_one_line(tmp_path, garbage):
    result = CliRunner().invoke(app, ["benchmark", "--out", str(tmp_path / "c"), "--objects",
                                      "mug", "--strategies", "random", "--seeds", "0",
                                      "--dask-scheduler", f"tcp://127.0.0.1:{garbage.port}"])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "is not a Dask scheduler" in lines[0], result.output


def test_a_real_scheduler_passes_the_check():
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp://",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        check_scheduler(cluster.scheduler_address)
        client = connect(cluster.scheduler_address)
        assert client.scheduler_info()["address"] == cluster.scheduler_address
        client.close()


def test_tls_needs_certificates_and_the_help_says_trust():
    with pytest.raises(ValueError, match="tls:// needs certificates"):
        check_scheduler("tls://127.0.0.1:1")
    with pytest.raises(ValueError, match="needs --dask-tls-ca and --dask-tls-cert"):
        security(None, None, None) or security(ca_file=None, cert_file=__file__)
    with pytest.raises(ValueError, match="protocol 'ucx' is not supported"):
        check_scheduler("ucx://host:1")
    text = CliRunner().invoke(app, ["benchmark", "--help"], terminal_width=200).output
    assert "TRUSTED" in text and "tls://" in text


@pytest.fixture(scope="module")
def certificates(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed")
    d = tmp_path_factory.mktemp("tls")
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                    "-subj", "/CN=localhost", "-addext", "subjectAltName=IP:127.0.0.1",
                    "-keyout", d / "key.pem", "-out", d / "cert.pem"],
                   check=True, capture_output=True)
    return d / "cert.pem", d / "key.pem"


def test_a_tls_scheduler_is_reached_with_certificates(certificates):
    cert, key = certificates
    from distributed.security import Security

    server_security = Security(tls_ca_file=str(cert), tls_scheduler_cert=str(cert),
                               tls_scheduler_key=str(key), tls_worker_cert=str(cert),
                               tls_worker_key=str(key), tls_client_cert=str(cert),
                               tls_client_key=str(key), require_encryption=True)
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tls://",
                                  host="127.0.0.1", security=server_security,
                                  dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tls://")
        client = connect(address, security(cert, cert, key))
        assert client.scheduler_info()["address"] == address
        client.close()


def test_tls_to_a_garbage_server_is_refused(certificates):
    cert, key = certificates
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.load_cert_chain(cert, key)
    server = Server(b"\xff" * 64, context)
    try:
        with pytest.raises(ValueError, match="is not a Dask scheduler"):
            check_scheduler(f"tls://127.0.0.1:{server.port}", security(cert, cert, key))
    finally:
        server.close()


def test_without_distributed_the_cli_says_install_the_extra(monkeypatch, garbage, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ValueError, match=r"gpatlas\[cluster\]"):
        connect(f"tcp://127.0.0.1:{garbage.port}")
    with pytest.raises(ValueError, match=r"gpatlas\[cluster\]"):
        security(__file__, __file__)
