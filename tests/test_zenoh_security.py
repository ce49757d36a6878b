"""Zenoh transport security on loopback: TLS, mTLS, user/password, access control.

Every case runs two (or three) real ``wavehil.shared.transport.Node`` sessions with
the settings passed exactly as ``--zenoh-config FILE`` passes them
(``TransportConfig(extra=...)``), several of them loaded from the example
files in ``docs/zenoh-security/``. Certificates are made per test session with
the ``openssl`` command line (a throwaway CA and a ``localhost`` certificate,
and a second, unrelated CA for the negative cases).

No case can hang: in peer/client mode a connection that fails does not raise
at open, so each case publishes repeatedly until the expected keys arrived or
a deadline passed; the keys that must be blocked get a further bounded wait
(:data:`NEGATIVE_WAIT_S`) after the allowed ones arrived, and every session is
closed by its context manager.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

zenoh = pytest.importorskip("zenoh")

from tests.support import free_port  # noqa: E402  (a locked port block: no bind-and-release race)
from wavehil.shared.transport import (  # noqa: E402
    Keys,
    Node,
    TransportConfig,
    _load_extra,
    add_transport_flags,
    transport_from_args,
)

pytestmark = pytest.mark.system  # real processes / Zenoh sessions on loopback

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "docs" / "zenoh-security"
#: Longest wait for data that must flow (it normally arrives in ~0.1 s).
POSITIVE_WAIT_S = 8.0
#: How long data that must be blocked is waited for, after the allowed data arrived.
NEGATIVE_WAIT_S = 1.5
PLACEHOLDER_DIR = "/etc/wavehil/"


# --------------------------------------------------------------------------- certificates
def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(
        ["openssl", *args], cwd=cwd, check=True, timeout=30, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )


def make_pki(d: Path, name: str) -> dict[str, Path]:
    """A CA and a CA-signed certificate for ``localhost`` (SAN DNS:localhost, IP:127.0.0.1), EC P-256."""
    d.mkdir(parents=True, exist_ok=True)
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    _openssl(
        "req",
        "-x509",
        *ec,
        "-keyout",
        f"{name}-ca.key",
        "-out",
        f"{name}-ca.crt",
        "-days",
        "2",
        "-subj",
        f"/CN=wavehil test CA {name}",
        "-addext",
        "basicConstraints=critical,CA:TRUE",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
        cwd=d,
    )
    _openssl(
        "req", *ec, "-keyout", f"{name}-localhost.key", "-out", f"{name}-localhost.csr", "-subj", "/CN=localhost", cwd=d
    )
    (d / f"{name}-ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=critical,digitalSignature\n"
        "extendedKeyUsage=serverAuth,clientAuth\n"
    )
    _openssl(
        "x509",
        "-req",
        "-in",
        f"{name}-localhost.csr",
        "-CA",
        f"{name}-ca.crt",
        "-CAkey",
        f"{name}-ca.key",
        "-CAcreateserial",
        "-out",
        f"{name}-localhost.crt",
        "-days",
        "2",
        "-extfile",
        f"{name}-ext.cnf",
        cwd=d,
    )
    return {
        "ca.crt": d / f"{name}-ca.crt",
        "localhost.key": d / f"{name}-localhost.key",
        "localhost.crt": d / f"{name}-localhost.crt",
    }


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    if shutil.which("openssl") is None:  # pragma: no cover - openssl is part of the test environment
        pytest.fail("the openssl command is needed to make test certificates")
    d = tmp_path_factory.mktemp("pki")
    return {"good": make_pki(d, "good"), "other": make_pki(d, "other")}


def example(name: str, files: dict[str, Path] | None = None, **override) -> dict:
    """Load an example file with the ``--zenoh-config`` loader; map /etc/wavehil/X to test files."""
    cfg = _load_extra(str(EXAMPLES / name))
    for key, value in cfg.items():
        if isinstance(value, str) and value.startswith(PLACEHOLDER_DIR):
            base = value[len(PLACEHOLDER_DIR) :].split("/")[-1]
            if base == "zenoh-users.txt":
                cfg[key] = str(EXAMPLES / "zenoh-users.txt")
            else:
                assert files is not None and base in files, f"no test file for {value}"
                cfg[key] = str(files[base])
    cfg.update(override)
    return cfg


# --------------------------------------------------------------------------- exchange helper
def exchange(
    listener: dict,
    connector: dict,
    keys,
    expect,
    scheme: str = "tcp",
    host: str = "127.0.0.1",
    listener_mode: str = "peer",
    connector_mode: str = "peer",
):
    """Subscribe to ``keys`` on the listening node, publish them from the connecting node.

    Returns ``(received keys, number of peers/routers the connector sees)``.
    Publishes until every key in ``expect`` arrived (at most POSITIVE_WAIT_S),
    then NEGATIVE_WAIT_S more for the others.
    """
    endpoint = f"{scheme}/{host}:{free_port()}"
    a = TransportConfig(mode=listener_mode, listen=(endpoint,), extra=tuple(listener.items()))
    b = TransportConfig(mode=connector_mode, connect=(endpoint,), extra=tuple(connector.items()))
    got: set[str] = set()
    with Node("ground", Keys(1), a, announce=False) as na, Node("vehicle", Keys(1), b, announce=False) as nb:
        for k in keys:
            na.subscribe(k, tag=k)
        pubs = [nb.publisher(k) for k in keys]
        start = time.monotonic()
        deadline = start + (POSITIVE_WAIT_S if expect else NEGATIVE_WAIT_S)
        settled = False
        while time.monotonic() < deadline:
            for p in pubs:
                p.put(b"wave")
            time.sleep(0.03)
            got |= {item.tag for item in na.drain()}
            if not settled and set(expect) <= got:
                settled = True
                deadline = min(deadline, time.monotonic() + NEGATIVE_WAIT_S)
            if got == set(keys):
                break
        peers = len(list(nb.session.info.peers_zid())) + len(list(nb.session.info.routers_zid()))
    return got, peers


KEY = "wavehil/1/wave/up/raw"


# --------------------------------------------------------------------------- TLS
def test_plain_tcp_control():
    assert exchange({}, {}, [KEY], [KEY]) == ({KEY}, 1)


def test_tls_right_ca_flows(pki):
    good = pki["good"]
    got, peers = exchange(
        example("tls-peer.json", good), example("tls-client.json", good), [KEY], [KEY], scheme="tls", host="localhost"
    )
    assert got == {KEY} and peers == 1


def test_tls_wrong_ca_blocks(pki):
    got, peers = exchange(
        example("tls-peer.json", pki["good"]),
        example("tls-client.json", pki["other"]),
        [KEY],
        [],
        scheme="tls",
        host="localhost",
    )
    assert got == set() and peers == 0


def test_tls_without_ca_blocks(pki):
    """No root CA configured: the system trust store does not know the test CA."""
    got, peers = exchange(example("tls-peer.json", pki["good"]), {}, [KEY], [], scheme="tls", host="localhost")
    assert got == set() and peers == 0


def test_tls_peer_file_works_on_both_ends(pki):
    """The mesh case: every peer listens and connects, so one file holds key, certificate and CA."""
    cfg = example("tls-peer.json", pki["good"])
    got, peers = exchange(cfg, cfg, [KEY], [KEY], scheme="tls", host="localhost")
    assert got == {KEY} and peers == 1


def test_mtls_client_certificate_required(pki):
    good, other = pki["good"], pki["other"]
    server = example("mtls-peer.json", good)
    got, peers = exchange(server, example("mtls-peer.json", good), [KEY], [KEY], scheme="tls", host="localhost")
    assert got == {KEY} and peers == 1
    # a client certificate from another CA (the client still trusts the server's CA)
    wrong = example("mtls-peer.json", other, **{"transport/link/tls/root_ca_certificate": str(good["ca.crt"])})
    got, peers = exchange(server, wrong, [KEY], [], scheme="tls", host="localhost")
    assert got == set() and peers == 0
    # no client certificate at all
    got, peers = exchange(server, example("tls-client.json", good), [KEY], [], scheme="tls", host="localhost")
    assert got == set() and peers == 0


# --------------------------------------------------------------------------- user / password
def _user(name: str, password: str | None = None) -> dict:
    return {
        "transport/auth/usrpwd/user": name,
        "transport/auth/usrpwd/password": password if password is not None else f"CHANGE-ME-{name}",
    }


def test_usrpwd_right_password_flows():
    listener = example("usrpwd-peer.json", **_user("ground"))
    got, peers = exchange(listener, example("usrpwd-peer.json"), [KEY], [KEY])
    assert got == {KEY} and peers == 1
    got, peers = exchange(listener, _user("netem"), [KEY], [KEY])  # credentials only, no dictionary
    assert got == {KEY} and peers == 1


@pytest.mark.parametrize(
    "creds",
    [_user("vehicle", "wrong"), _user("intruder"), {}],
    ids=["wrong-password", "unknown-user", "no-credentials"],
)
def test_usrpwd_wrong_credentials_blocked(creds):
    got, peers = exchange(example("usrpwd-peer.json", **_user("ground")), creds, [KEY], [])
    assert got == set() and peers == 0


# --------------------------------------------------------------------------- access control
def test_access_control_one_key_allowed():
    acl = {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {
                "id": "setpoints",
                "messages": ["put", "declare_subscriber"],
                "flows": ["ingress", "egress"],
                "permission": "allow",
                "key_exprs": ["wavehil/1/setpoint"],
            }
        ],
        "subjects": [{"id": "anyone"}],
        "policies": [{"rules": ["setpoints"], "subjects": ["anyone"]}],
    }
    keys = ["wavehil/1/setpoint", "wavehil/1/mode"]
    assert exchange({}, {}, keys, keys)[0] == set(keys)  # control: both flow without the ACL
    got, peers = exchange({"access_control": acl}, {}, keys, ["wavehil/1/setpoint"])
    assert got == {"wavehil/1/setpoint"} and peers == 1
    got, peers = exchange({}, {"access_control": acl}, keys, ["wavehil/1/setpoint"])  # enforced by the sender
    assert got == {"wavehil/1/setpoint"} and peers == 1


def test_access_control_vehicle_example():
    """docs/zenoh-security/acl-vehicle.json on the subscribing side: its inputs flow, other keys do not."""
    keys = ["wavehil/1/wave/down/delivered", "wavehil/1/mode", "wavehil/1/setpoint", "wavehil/1/netem/control"]
    allowed = ["wavehil/1/wave/down/delivered", "wavehil/1/mode"]
    got, peers = exchange(example("acl-vehicle.json"), {}, keys, allowed)
    assert got == set(allowed) and peers == 1


def test_access_control_router_example_per_user():
    """docs/zenoh-security/acl-router.json in a router: each user may publish only its role's keys."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = TransportConfig(mode="router", listen=(endpoint,), extra=tuple(example("acl-router.json").items()))

    def client(user):
        return TransportConfig(mode="client", connect=(endpoint,), extra=tuple(_user(user).items()))

    up, down = "wavehil/1/wave/up/raw", "wavehil/1/wave/down/raw"
    got: set[tuple[str, str]] = set()
    with (
        Node("router", Keys(1), router, announce=False),
        Node("vehicle", Keys(1), client("vehicle")) as veh,
        Node("ground", Keys(1), client("ground")) as gnd,
    ):
        gnd.subscribe(up, tag="ground<-vehicle:up")
        gnd.subscribe(down, tag="ground<-vehicle:down")
        veh.subscribe(down, tag="vehicle<-ground:down")
        veh.subscribe(up, tag="vehicle<-ground:up")
        gnd.watch_presence()
        vpub = {k: veh.publisher(k) for k in (up, down)}
        gpub = {k: gnd.publisher(k) for k in (up, down)}
        expect = {"ground<-vehicle:up", "vehicle<-ground:down"}
        deadline = time.monotonic() + POSITIVE_WAIT_S
        settled = False
        while time.monotonic() < deadline:
            for k in (up, down):
                vpub[k].put(b"vehicle")
                gpub[k].put(b"ground")
            time.sleep(0.03)
            for node, me in ((gnd, b"ground"), (veh, b"vehicle")):
                got |= {item.tag for item in node.drain() if item.payload != me}  # local deliveries skip the ACL
            if not settled and expect <= got:
                settled = True
                deadline = time.monotonic() + NEGATIVE_WAIT_S
        presence = gnd.presence.snapshot()
    assert got == expect
    assert {"vehicle", "ground"} <= presence  # liveliness passes the ACL


# --------------------------------------------------------------------------- files and the CLI path
@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.glob("*.json")))
def test_example_files_are_valid_zenoh_settings(name, pki):
    """Every example loads with the --zenoh-config loader and every key is accepted by zenoh.Config."""
    raw = json.loads((EXAMPLES / name).read_text())
    assert isinstance(raw, dict) and raw
    files = {**pki["good"]}
    TransportConfig(extra=tuple(example(name, files).items())).zenoh_config()


def test_zenoh_config_flag_reaches_the_session(pki, tmp_path):
    """``--zenoh-config FILE`` with explicit TLS endpoints, as a process would parse it."""
    good = pki["good"]
    cfg_file = tmp_path / "tls.json"
    cfg_file.write_text(json.dumps(example("tls-peer.json", good)))
    port = free_port()
    parser = argparse.ArgumentParser()
    add_transport_flags(parser)
    listen = transport_from_args(
        parser.parse_args(["--zenoh-config", str(cfg_file), "--listen", f"tls/localhost:{port}"]), "ground"
    )
    connect = transport_from_args(
        parser.parse_args(["--zenoh-config", str(cfg_file), "--connect", f"tls/localhost:{port}"]), "vehicle"
    )
    assert dict(listen.extra)["transport/link/tls/root_ca_certificate"] == str(good["ca.crt"])
    got: set[str] = set()
    with Node("ground", Keys(1), listen, announce=False) as a, Node("vehicle", Keys(1), connect, announce=False) as b:
        a.subscribe(KEY, tag=KEY)
        pub = b.publisher(KEY)
        deadline = time.monotonic() + POSITIVE_WAIT_S
        while time.monotonic() < deadline and not got:
            pub.put(b"x")
            time.sleep(0.03)
            got |= {i.tag for i in a.drain()}
    assert got == {KEY}


def test_local_demo_is_unsecured_by_default():
    """Security is opt-in: the default local mesh has no TLS/auth/ACL settings and uses tcp on 127.0.0.1."""
    from wavehil.shared.transport import local_mesh

    for role in ("vehicle", "ground", "netem", "dashboard"):
        cfg = local_mesh(role)
        assert cfg.extra == ()
        assert all(ep.startswith("tcp/127.0.0.1:") for ep in cfg.listen + cfg.connect)
