"""Issue 9: Zenoh's own usrpwd authentication and access control, enforced by a real
`robovie router` process (a Zenoh session in router mode; the checks run in Zenoh's Rust
core), with every other process its client under its own credentials.

* only the corrector's credentials get offsets to the bridge (the bridge's status never
  counts an attacker's, an attacker-only marker never reaches a legitimate subscriber);
* the same for robovie/imu/raw (only the usb-bridge) and robovie/vgyro (vgyro-sim, camera);
* wrong, unknown or missing credentials are refused a session at all;
* `robovie up --secure` runs the whole pipeline through the router.
"""
from __future__ import annotations

import json
import os
import queue
import socket
import sys
import time
from pathlib import Path

import pytest
import zenoh

from conftest import REPO, wait_for
from robovie import bus
from robovie.bus import security
from robovie.config import common_defaults
from robovie.bus.session import open_session
from robovie.bus.tools import query_json, raw_publisher, subscribe_queue
pytestmark = pytest.mark.integration
MARKER = "attacker-marker"


# ----------------------------------------------------------------------------- helpers

@pytest.fixture
def secure(tmp_path, port_base, monkeypatch):
    """Fresh credentials outside the repo, secure mode for every process this test starts."""
    sdir = tmp_path / "secrets"
    security.init_secrets(sdir)
    monkeypatch.setenv("ROBOVIE_ZENOH_SECURE", "1")
    monkeypatch.setenv("ROBOVIE_SECRETS_DIR", str(sdir))
    monkeypatch.delenv("ROBOVIE_ZENOH_CREDENTIALS", raising=False)
    return sdir


def _router_port(port_base: int) -> int:
    return port_base + common_defaults()["zenoh"]["router_slot"]


def _port_open(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def start_router(procs, port_base, sdir):
    p = procs.robovie("router", "router", "--secrets-dir", str(sdir))
    wait_for(lambda: _port_open(_router_port(port_base)), 15, 0.05, "the router listening")
    assert p.poll() is None
    return p


class Client:
    """A test's own Zenoh client of the router, authenticated as ``identity`` (or with the
    credentials file ``creds``)."""

    def __init__(self, identity: str | None = None, creds: Path | None = None):
        cfg = common_defaults()
        z = dict(cfg["zenoh"])
        if creds is not None:
            z["credentials"] = str(creds)
        else:
            z["user"] = identity
        self.session = open_session({**cfg, "zenoh": z}, None)
        self.queues: dict[str, queue.Queue] = {}
        self._subs = []

    def listen(self, key: str) -> queue.Queue:
        sub, q = subscribe_queue(self.session, key)
        self._subs.append(sub)
        self.queues[key] = q
        return q

    def status(self, service: str):
        r = query_json(self.session, bus.status_key(service), timeout_s=1.0)
        return r[0] if r else None

    def close(self):
        self.session.close()


@pytest.fixture
def clients():
    made: list[Client] = []

    def make(*a, **kw) -> Client:
        c = Client(*a, **kw)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def drain(q: queue.Queue) -> list[dict]:
    out = []
    while True:
        try:
            key, payload, _zts, _recv = q.get_nowait()
        except queue.Empty:
            return out
        out.append(bus.decode(key, payload))


def offsets_msg(seq: int, reason: str) -> bytes:
    return bus.encode(bus.OFFSETS, dict(seq=seq, t=time.time(), offsets_deg={"left_knee": 7.5},
                                        active=True, reason=reason))


def raw_msg(seq: int, source: str) -> bytes:
    return bus.encode(bus.IMU_RAW, dict(seq=seq, t=time.time(), acc_x_counts=1, acc_y_counts=2,
                                        acc_z_counts=-1000, gyro_x_counts=0, gyro_y_counts=0,
                                        pose_status=0, source=source))


def vgyro_msg(seq: int, source: str) -> bytes:
    return bus.encode(bus.VGYRO, dict(seq=seq, t=time.time(), quat_wxyz=[1.0, 0.0, 0.0, 0.0],
                                      source=source))


def put_burst(client: Client, key: str, make, marker: str, n: int = 20) -> None:
    put = raw_publisher(client.session, key, block=True)
    for i in range(n):
        put(make(i, marker))
        time.sleep(0.005)


# ----------------------------------------------------------------------------- tests

def test_wrong_unknown_or_missing_credentials_are_refused_a_session(procs, port_base, secure, tmp_path,
                                                                    clients):
    start_router(procs, port_base, secure)
    ok = clients("tools")  # the control: right credentials, same router, same code path
    assert len(list(ok.session.info.routers_zid())) == 1
    user, pw = security.load_credentials(security.credentials_path(secure, "corrector"))
    cases = {"wrong password": {"user": user, "password": pw[:-2] + "xx"},
             "unknown user": {"user": "mallory", "password": pw}}
    for what, creds in cases.items():
        f = tmp_path / f"{what.replace(' ', '-')}.json"
        fd = os.open(f, os.O_WRONLY | os.O_CREAT, 0o600)
        os.write(fd, json.dumps(creds).encode())
        os.close(fd)
        with pytest.raises(zenoh.ZError):
            Client(creds=f).close()
    # no credentials at all: a plain client of the router, and a plain peer
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{_router_port(port_base)}"]))
    with pytest.raises(zenoh.ZError):
        zenoh.open(c).close()
    c.insert_json5("mode", '"peer"')
    with zenoh.open(c) as peer:  # a peer opens alone, but the router never takes it in
        time.sleep(1.0)
        assert list(peer.info.routers_zid()) == [] and list(peer.info.peers_zid()) == []
    assert "router" in procs.log_of("router")


def test_only_the_corrector_gets_offsets_to_the_bridge(procs, port_base, secure, tmp_path, clients):
    start_router(procs, port_base, secure)
    sock = str(tmp_path / "sim.sock")
    procs.sim(sock)
    procs.bridge_to(sock)
    observer = clients("recorder")          # a legitimate subscriber of robovie/offsets
    got = observer.listen(bus.OFFSETS)
    wait_for(lambda: (st := observer.status("usb-bridge")) and st["extra"]["connected"], 25, 0.2,
             "the bridge connected to the simulated board, through the router")

    for who in ("fusion", "tools", "slope-estimator"):  # a compromised service, an operator's tools
        put_burst(clients(who), bus.OFFSETS, offsets_msg, MARKER)
    time.sleep(1.0)
    st = observer.status("usb-bridge")
    assert st["inputs"].get(bus.OFFSETS, {}).get("received", 0) == 0, st["inputs"]
    assert st["extra"]["offsets_accepted"] == 0
    assert [m for m in drain(got) if m["reason"] == MARKER] == []

    # the same puts with the corrector's credentials arrive: the identity is what differs
    put_burst(clients("corrector"), bus.OFFSETS, offsets_msg, "from-the-corrector-identity", 10)
    wait_for(lambda: observer.status("usb-bridge")["inputs"].get(bus.OFFSETS, {}).get("received", 0) >= 10,
             10, 0.1, "the corrector identity's offsets at the bridge")
    assert sum(m["reason"] == "from-the-corrector-identity" for m in drain(got)) == 10
    # and the real corrector's offsets flow
    procs.service("corrector")
    wait_for(lambda: observer.status("usb-bridge")["inputs"][bus.OFFSETS]["received"] >= 40, 25, 0.2,
             "the corrector service's offsets at the bridge")
    later = drain(got)
    assert len(later) >= 20 and not any(m["reason"] == MARKER for m in later)


def test_only_the_bridge_puts_imu_raw(procs, port_base, secure, tmp_path, clients):
    start_router(procs, port_base, secure)
    procs.service("fusion")
    observer = clients("slope-estimator")   # a legitimate subscriber of robovie/imu/raw
    got = observer.listen(bus.IMU_RAW)
    wait_for(lambda: observer.status("fusion"), 25, 0.2, "fusion up, through the router")
    for who in ("corrector", "tools", "sim"):
        put_burst(clients(who), bus.IMU_RAW, raw_msg, MARKER)
    time.sleep(1.0)
    st = observer.status("fusion")
    assert st["inputs"].get(bus.IMU_RAW, {}).get("received", 0) == 0, st["inputs"]
    assert st["outputs"].get(bus.ORIENT, {}).get("published", 0) == 0
    assert drain(got) == []
    # the real bridge's samples arrive at fusion and at the subscriber
    sock = str(tmp_path / "sim.sock")
    procs.sim(sock)
    procs.bridge_to(sock)
    wait_for(lambda: observer.status("fusion")["inputs"].get(bus.IMU_RAW, {}).get("received", 0) > 100,
             25, 0.2, "the bridge's imu/raw at fusion")
    msgs = drain(got)
    assert len(msgs) > 100 and {m.get("source") for m in msgs} == {"usb"}


def test_vgyro_only_from_trusted_sources_and_every_key_only_from_its_writer(procs, port_base, secure,
                                                                             clients):
    """The whole write matrix through the router, without services: each key accepts its
    writer's identity and no other."""
    start_router(procs, port_base, secure)
    observer = clients("tools")
    keys = {bus.OFFSETS: (offsets_msg, {"corrector"}), bus.IMU_RAW: (raw_msg, {"usb-bridge"}),
            bus.VGYRO: (vgyro_msg, {"vgyro-sim", "camera"})}
    qs = {k: observer.listen(k) for k in keys}
    time.sleep(0.5)
    writers = ("usb-bridge", "fusion", "corrector", "sim", "vgyro-sim", "camera", "tools", "launcher")
    sessions = {w: clients(w) for w in writers}
    for key, (make, _allowed) in keys.items():
        for w in writers:
            put_burst(sessions[w], key, make, f"from-{w}", 3)
    time.sleep(1.0)
    for key, (_make, allowed) in keys.items():
        seen = {m["reason"] if key == bus.OFFSETS else m["source"] for m in drain(qs[key])}
        assert seen == {f"from-{w}" for w in allowed}, (key, seen)


def test_router_on_a_taken_port_exits_with_a_clear_error(procs, port_base, secure):
    with socket.socket() as held:
        held.bind(("127.0.0.1", _router_port(port_base)))
        held.listen()
        p = procs.robovie("router", "router", "--secrets-dir", str(secure))
        assert p.wait(30) == 3
    log = procs.log_of("router")
    assert f"cannot listen on tcp/127.0.0.1:{_router_port(port_base)}" in log and "ROBOVIE_ZENOH_PORT_BASE" in log
    assert "Traceback" not in log, log


def test_robovie_up_secure_runs_the_pipeline_through_the_router(procs, port_base, secure, tmp_path,
                                                                clients):
    up = procs.start("up", [sys.executable, "-m", "robovie.cli", "up", "--secure", "--secrets-dir", str(secure),
                            "--sim-socket", str(tmp_path / "sim.sock"), "--without", "recorder",
                            "--status-every", "0"])
    wait_for(lambda: _port_open(_router_port(port_base)), 15, 0.1, "the router")
    observer = clients("tools")
    stages = ("usb-bridge", "fusion", "slope-estimator", "corrector")
    wait_for(lambda: all(observer.status(s) for s in stages), 40, 0.3, "every stage through the router")
    wait_for(lambda: observer.status("usb-bridge")["inputs"].get(bus.OFFSETS, {}).get("received", 0) > 20,
             20, 0.3, "offsets from the corrector at the bridge")
    for s in stages:
        st = observer.status(s)
        z = st["config"]["zenoh"]
        # no peer mesh: nothing listens on a service's peer slot; all traffic via the router
        assert not _port_open(port_base + z["slots"][s]), f"{s} listens on its peer slot"
    wait_for(lambda: (f := observer.status("fusion")) and f["inputs"].get(bus.IMU_RAW, {}).get("received", 0) > 100
             and f["outputs"].get(bus.ORIENT, {}).get("published", 0) > 100, 20, 0.3,
             "fusion turning the bridge's samples into orientations, through the router")
    got = observer.listen(bus.OFFSETS)
    time.sleep(0.3)
    put_burst(clients("tools"), bus.OFFSETS, offsets_msg, MARKER)
    time.sleep(0.5)
    legit = drain(got)
    assert len(legit) >= 10 and not any(m["reason"] == MARKER for m in legit)
    assert up.poll() is None


# ----------------------------------------------------------------------------- deployment files

def test_compose_router_enforces_the_same_rules_and_every_service_has_its_own_credentials():
    import yaml
    a = json.loads(zenoh.Config.from_file(str(REPO / "deploy/zenoh/router.json5")).get_json("access_control"))
    c = zenoh.Config()
    c.insert_json5("access_control", security.acl_text())
    assert a == json.loads(c.get_json("access_control")) and a["enabled"] and a["default_permission"] == "deny"
    router = zenoh.Config.from_file(str(REPO / "deploy/zenoh/router.json5"))
    # the dictionary secrets-init writes into the router's own volume (compose.yaml)
    assert json.loads(router.get_json("transport/auth/usrpwd"))["dictionary_file"] == \
        "/var/lib/robovie/router/router-dictionary.txt"
    compose = yaml.safe_load((REPO / "compose.yaml").read_text())
    assert "id-router:/var/lib/robovie/router:ro" in compose["services"]["zenoh-router"]["volumes"]
    for name, svc in compose["services"].items():
        if name in ("zenoh-router", "secrets-init"):
            continue
        ident = (svc.get("labels") or {}).get("robovie.service") or name
        assert ident in security.IDENTITIES
        assert f"id-{ident}:/var/lib/robovie/identity:ro" in svc["volumes"], name
        assert svc["environment"]["ROBOVIE_ZENOH_SECURE"] == "1"
        assert svc["environment"]["ROBOVIE_ZENOH_CREDENTIALS"] == "/var/lib/robovie/identity/credentials.json"
    # every identity the ACL names can be generated, and no other
    named = {u for s in a["subjects"] for u in s.get("usernames", [])}
    assert named == set(security.IDENTITIES)


def test_secrets_init_makes_private_files_outside_the_repo_and_keeps_existing_ones(tmp_path):
    d = tmp_path / "s"
    r1 = security.init_secrets(d)
    assert sorted(r1["created"]) == sorted(security.IDENTITIES)
    assert os.stat(d).st_mode & 0o777 == 0o700
    pws = {}
    for ident in security.IDENTITIES:
        f = security.credentials_path(d, ident)
        assert os.stat(f).st_mode & 0o777 == 0o600
        user, pws[ident] = security.load_credentials(f)
        assert user == ident and len(pws[ident]) >= 30
    assert len(set(pws.values())) == len(pws)  # one random password each
    dic = security.dictionary_path(d)
    assert os.stat(dic).st_mode & 0o777 == 0o600
    assert dict(line.split(":", 1) for line in dic.read_text().split()) == pws
    r2 = security.init_secrets(d)
    assert r2["created"] == [] and security.load_credentials(security.credentials_path(d, "corrector"))[1] == pws["corrector"]
    r3 = security.init_secrets(d, force=True)
    assert security.load_credentials(security.credentials_path(d, "corrector"))[1] != pws["corrector"]
    assert sorted(r3["created"]) == sorted(security.IDENTITIES)
    with pytest.raises(security.SecretsError):
        security.init_secrets(REPO / "secrets-here")
    assert not (REPO / "secrets-here").exists()
    os.chmod(security.credentials_path(d, "fusion"), 0o644)
    with pytest.raises(security.SecretsError, match="readable by others"):
        security.load_credentials(security.credentials_path(d, "fusion"))


# ----------------------------------------------------------------------------- TLS (loopback)

_CERTS = """set -e
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout ca.key -out ca.pem -days 1 \
  -subj /CN=robovie-test-ca 2>/dev/null
printf "subjectAltName=IP:127.0.0.1,DNS:localhost\\nbasicConstraints=CA:FALSE\\nkeyUsage=digitalSignature\\nextendedKeyUsage=serverAuth,clientAuth\\n" > ext.cnf
for cn in router corrector tools; do
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -keyout $cn.key -out $cn.csr -subj /CN=$cn 2>/dev/null
  openssl x509 -req -in $cn.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out $cn.pem -days 1 -extfile ext.cnf 2>/dev/null
done
"""


def test_tls_with_mutual_certificates_and_acl_subjects_by_common_name(tmp_path, port_base):
    """docs/security.md's multi-host recipe on loopback: the tls transport with mTLS, and
    the corrector's subject requiring username *and* certificate CN. (The router here is a
    router-mode session in the test process: a config check of Zenoh's TLS + ACL.)"""
    import shutil
    import subprocess
    from robovie.bus.router import router_config
    if not shutil.which("openssl"):
        pytest.skip("no openssl to make test certificates")
    d = tmp_path / "pki"
    d.mkdir()
    subprocess.run(["bash", "-c", _CERTS], cwd=d, check=True, timeout=60)
    sdir = tmp_path / "secrets"
    security.init_secrets(sdir)
    c = zenoh.Config()
    c.insert_json5("access_control", security.acl_text())
    acl = json.loads(c.get_json("access_control"))
    for s in acl["subjects"]:
        if s["id"] == "corrector":
            s["cert_common_names"] = ["corrector"]
    ep = f"tls/127.0.0.1:{port_base + 11}"
    rc = router_config([ep], str(security.dictionary_path(sdir)), json.dumps(acl))
    for k, v in dict(root_ca_certificate=str(d / "ca.pem"), listen_private_key=str(d / "router.key"),
                     listen_certificate=str(d / "router.pem"), enable_mtls=True).items():
        rc.insert_json5(f"transport/link/tls/{k}", json.dumps(v))

    def client(user: str, cn: str | None):
        cc = zenoh.Config()
        cc.insert_json5("mode", '"client"')
        cc.insert_json5("scouting/multicast/enabled", "false")
        cc.insert_json5("connect/endpoints", json.dumps([ep]))
        u, pw = security.load_credentials(security.credentials_path(sdir, user))
        cc.insert_json5("transport/auth/usrpwd/user", json.dumps(u))
        cc.insert_json5("transport/auth/usrpwd/password", json.dumps(pw))
        cc.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(d / "ca.pem")))
        if cn:
            cc.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(d / f"{cn}.key")))
            cc.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(d / f"{cn}.pem")))
            cc.insert_json5("transport/link/tls/enable_mtls", "true")
        return zenoh.open(cc)

    with zenoh.open(rc):
        got: list[bytes] = []
        with client("tools", "tools") as obs:
            sub = obs.declare_subscriber(bus.OFFSETS, lambda s: got.append(s.payload.to_bytes()))
            time.sleep(0.5)
            with client("corrector", "corrector") as good, client("corrector", "tools") as wrong_cert:
                good.put(bus.OFFSETS, b"username and CN both corrector")
                wrong_cert.put(bus.OFFSETS, b"corrector's password, tools' certificate")
                time.sleep(0.8)
            sub.undeclare()
        assert got == [b"username and CN both corrector"]
        with pytest.raises(zenoh.ZError):   # no client certificate: no TLS session
            client("tools", None).close()
