"""Zenoh's own security on the live path (docs/operations.md, "Securing the live path").

Real Zenoh sessions on loopback, on explicit free ports, never multicast: a router opened
as the service opens one (`transport.zenoh_config` over a configuration file) and rigs
opened as the SDK opens them (`client_config`). User and password, the documented access
control rules, TLS and mutual TLS, the largest message (sent from another process);
then `mdssb serve` with the two documented files, end to end through `StudentSession`.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import re
import subprocess
import sys
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import httpx
import pytest
import zenoh
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
from fastapi.testclient import TestClient
from mdssb_client import Client, ConnectionFailed, StudentSession
from mdssb_client.live import MAX_MESSAGE_BYTES as SDK_MAX_MESSAGE_BYTES
from mdssb_client.live import client_config
from pydantic import ValidationError
from support import expert_library, kill_all, start_service, wait_until

from mdssb import synthetic
from service.app import create_app
from service.live.sealing import OVERHEAD
from service.live.timing import Busy
from service.live.transport import MAX_MESSAGE_BYTES, Transport, free_port, zenoh_config
from service.live.wire import MAX_PAYLOAD_BYTES, SAMPLES_KEYS, session_key
from service.settings import Settings
from service.tools.rig import paced

pytestmark = pytest.mark.timeout(60)

DOCS = Path(__file__).resolve().parents[3] / "docs" / "operations.md"
ROS_DOCS = DOCS.with_name("ros2.md")
MiB = 1024 * 1024
#: Long enough for a message on loopback to have arrived if it was going to.
SETTLE_S = 0.3


# -- configurations -----------------------------------------------------------------------

def documented(name: str, folder: Path, doc: Path = DOCS) -> str:
    """The JSON5 block of ``doc`` (docs/operations.md) headed ``// /etc/mdssb/zenoh/{name}``,
    with its files in ``folder``."""
    blocks = re.findall(r"```json5\n(// /etc/mdssb/zenoh/(\S+)\n.*?)```", doc.read_text(),
                        re.S)
    return {found: text for text, found in blocks}[name].replace("/etc/mdssb/zenoh/",
                                                                  f"{folder}/")


def write(folder: Path, value: dict | str) -> Path:
    """A Zenoh configuration file in ``folder``: ``value`` as JSON, or JSON5 text."""
    path = folder / f"zenoh-{uuid.uuid4().hex[:8]}.json5"
    path.write_text(value if isinstance(value, str) else json.dumps(value))
    return path


def usrpwd(user: str, password: str) -> dict:
    return {"auth": {"usrpwd": {"user": user, "password": password}}}


def users(folder: Path, **passwords: str) -> dict:
    """The router's side of user and password: a dictionary file of ``passwords``."""
    path = folder / "users.txt"
    path.write_text("".join(f"{user.replace('_', '-')}:{password}\n"
                            for user, password in passwords.items()))
    return {"auth": {"usrpwd": {"dictionary_file": str(path)}}}


def loopback(protocol: str = "tcp") -> str:
    return f"{protocol}/127.0.0.1:{free_port()}"


@contextmanager
def router(folder: Path, listen: str, **file):
    """A Zenoh router opened as the service opens its session, over ``file``'s keys."""
    with zenoh.open(zenoh_config("router", [listen], [], base=write(folder, file))) as session:
        yield session


def rig(folder: Path, endpoint: str, **file) -> zenoh.Session:
    """A Zenoh session opened as the SDK opens a rig's, over ``file``'s keys."""
    return zenoh.open(client_config(zenoh, endpoint, write(folder, file)))


def collect(session: zenoh.Session, key: str) -> list[tuple[str, bytes]]:
    """What a subscriber to ``key`` on ``session`` receives."""
    got: list[tuple[str, bytes]] = []
    session.declare_subscriber(key, lambda s: got.append((str(s.key_expr),
                                                          s.payload.to_bytes())))
    return got


# -- certificates ------------------------------------------------------------------------

def _pem(folder: Path, name: str, key, cert) -> None:
    (folder / f"{name}.key").write_bytes(key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption()))
    (folder / f"{name}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def certificates(folder: Path, ca_name: str = "ca",
                 names: tuple[str, ...] = ("localhost", "127.0.0.1")) -> Path:
    """A CA (``{ca_name}.pem``) and what it signed: ``server`` for ``names`` and
    ``client``, a rig's (``.pem`` and ``.key`` each). ``folder``."""
    now = datetime.datetime.now(datetime.UTC)
    ca_key = ec.generate_private_key(ec.SECP256R1())
    issuer = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, f"MDSSB test {ca_name}")])

    def certificate(subject, public_key):
        return (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer)
                .public_key(public_key).serial_number(x509.random_serial_number())
                .not_valid_before(now - datetime.timedelta(minutes=5))
                .not_valid_after(now + datetime.timedelta(days=1)))

    ca = (certificate(issuer, ca_key.public_key())
          .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
          .sign(ca_key, hashes.SHA256()))
    _pem(folder, ca_name, ca_key, ca)
    for name, usage in (("server", ExtendedKeyUsageOID.SERVER_AUTH),
                        ("client", ExtendedKeyUsageOID.CLIENT_AUTH)):
        key = ec.generate_private_key(ec.SECP256R1())
        builder = certificate(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME,
                                                            f"mdssb-{name}")]),
                              key.public_key()).add_extension(
            x509.ExtendedKeyUsage([usage]), critical=False)
        if name == "server":
            builder = builder.add_extension(x509.SubjectAlternativeName([
                x509.IPAddress(ipaddress.ip_address(n)) if n[0].isdigit() else x509.DNSName(n)
                for n in names]), critical=False)
        _pem(folder, name, key, builder.sign(ca_key, hashes.SHA256()))
    return folder


# -- a publisher in a process of its own -------------------------------------------------

# Zenoh's defaults apart from the link: a 1 GiB limit and shared memory on, as anyone's.
PUBLISHER = """
import json, sys, time, zenoh
endpoint, key, sizes, base = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
config = zenoh.Config.from_file(base[0]) if base else zenoh.Config()
for name, value in {"mode": "client", "connect/endpoints": [endpoint],
                    "scouting/multicast/enabled": False}.items():
    config.insert_json5(name, json.dumps(value))
with zenoh.open(config) as session:
    publisher = session.declare_publisher(
        key, congestion_control=zenoh.CongestionControl.BLOCK)
    while not publisher.matching_status.matching:
        time.sleep(0.01)
    for n in map(int, sizes.split(",")):
        publisher.put(bytes([n % 251]) * n)
    print("sent", flush=True)
    sys.stdin.read()  # until the test is done: closing at once may drop what is queued
"""


@contextmanager
def published(endpoint: str, key: str, sizes: list[int], base: Path | None = None):
    """Payloads of ``sizes`` bytes put on ``key`` by another process, in order."""
    process = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER, endpoint, key, ",".join(map(str, sizes)),
         *([str(base)] if base else [])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline() == "sent\n"
        yield
    finally:
        process.stdin.close()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


# -- settings ------------------------------------------------------------------------------

def test_settings_name_a_zenoh_config_that_is_missing_or_unreadable(tmp_path, monkeypatch):
    with pytest.raises(ValidationError, match=r"MDSSB_ZENOH_CONFIG: \S*missing.json5 is not a "
                                              "file"):
        Settings(zenoh_config=tmp_path / "missing.json5")
    for text in ("{mode: ", '{"bogus": 1}', '{"transport": {"auth": 3}}'):
        with pytest.raises(ValidationError, match="MDSSB_ZENOH_CONFIG: .* is not a Zenoh "
                                                  "configuration"):
            Settings(zenoh_config=write(tmp_path, text))
    good = write(tmp_path, {"transport": usrpwd("rig-01", "pw")})
    monkeypatch.setenv("MDSSB_ZENOH_CONFIG", str(good))
    assert Settings().zenoh_config == good
    monkeypatch.setenv("MDSSB_ZENOH_CONFIG", "")
    assert Settings().zenoh_config is None


def test_a_file_may_not_set_what_the_settings_set(tmp_path):
    listen = loopback()
    for file, setting in (({"listen": {"endpoints": ["tcp/0.0.0.0:7447"]}},
                           "MDSSB_ZENOH_LISTEN"),
                          ({"mode": "peer"}, "MDSSB_ZENOH_MODE"),
                          ({"scouting": {"multicast": {"enabled": True}}},
                           "MDSSB_ZENOH_MULTICAST"),
                          ({"transport": {"link": {"rx": {"max_message_size": 8 * MiB}}}},
                           "MDSSB_ZENOH_MAX_MESSAGE_BYTES")):
        settings = Settings(zenoh_listen=listen, zenoh_config=write(tmp_path, file))
        with pytest.raises(RuntimeError, match=f"sets .* which the service sets from {setting}"):
            Transport(settings, Busy()).open()
    # What agrees with the settings is taken, with the rest of the file.
    settings = Settings(zenoh_listen=listen, zenoh_config=write(
        tmp_path, {"mode": "router", "listen": {"endpoints": [listen]},
                   "transport": usrpwd("service", "pw")}))
    transport = Transport(settings, Busy())
    transport.open()
    try:
        assert transport.endpoints == [listen]
    finally:
        transport.close()


def test_the_largest_message_is_set_near_the_payload_limit_on_both_sides(tmp_path):
    base = write(tmp_path, {"transport": usrpwd("rig-01", "pw")})
    assert Settings().zenoh_max_message_bytes == MAX_MESSAGE_BYTES == SDK_MAX_MESSAGE_BYTES
    assert MAX_PAYLOAD_BYTES + OVERHEAD < MAX_MESSAGE_BYTES <= MAX_PAYLOAD_BYTES + 64 * 1024
    for config in (zenoh_config("router", [], [], base=base),
                   client_config(zenoh, "tcp/127.0.0.1:7447", base)):
        assert json.loads(config.get_json("transport/link/rx/max_message_size")) \
            == MAX_MESSAGE_BYTES
        assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
        assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "rig-01"


# -- user and password ---------------------------------------------------------------------

def test_only_a_listed_user_with_its_password_gets_through(tmp_path):
    listen = loopback()
    with router(tmp_path, listen, transport=users(tmp_path, rig_01="right")) as service:
        got = collect(service, SAMPLES_KEYS)
        with rig(tmp_path, listen, transport=usrpwd("rig-01", "right")) as good:
            good.put(session_key("a", "samples"), b"rows")
            wait_until(lambda: got, "the listed rig's sample", timeout=5)
        # A client (what the SDK opens) is refused in the handshake: its open fails.
        for file in ({"transport": usrpwd("rig-01", "wrong")},
                     {"transport": usrpwd("rig-02", "right")}, {}):
            with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
                rig(tmp_path, listen, **file)
        # A peer opens its session anyway, with no route to the router: nothing arrives.
        with zenoh.open(zenoh_config("peer", [], [listen], base=write(
                tmp_path, {"transport": usrpwd("rig-01", "wrong")}))) as peer:
            assert peer.info.routers_zid() == [] and peer.info.peers_zid() == []
            peer.put(session_key("a", "samples"), b"forged")
            time.sleep(SETTLE_S)
        assert got == [(session_key("a", "samples"), b"rows")]


# -- access control --------------------------------------------------------------------------

def test_the_documented_rules_keep_a_rig_user_to_the_session_keys(tmp_path):
    certificates(tmp_path)
    rules = json.loads(zenoh.Config.from_json5(documented("service.json5", tmp_path))
                       .get_json("access_control"))
    listen, one = loopback(), str(uuid.uuid4())
    transport = users(tmp_path, rig_01="pw1", rig_02="pw2", visitor="pw3")
    with router(tmp_path, listen, transport=transport, access_control=rules) as service:
        samples = collect(service, SAMPLES_KEYS)
        with rig(tmp_path, listen, transport=usrpwd("rig-01", "pw1")) as legit, \
                rig(tmp_path, listen, transport=usrpwd("rig-02", "pw2")) as spy, \
                rig(tmp_path, listen, transport=usrpwd("rig-02", "pw2")) as forger, \
                rig(tmp_path, listen, transport=usrpwd("visitor", "pw3")) as visitor:
            # Declarations the rules deny raise nothing on the rig's side; they are dropped.
            spied = [collect(spy, key) for key in ("mdssb/**", "**", SAMPLES_KEYS,
                                                   session_key(one, "samples"))]
            visited = collect(visitor, session_key(one, "labels"))
            events = [collect(legit, session_key(one, kind)) for kind in ("labels", "feedback")]
            publisher = legit.declare_publisher(session_key(one, "samples"))
            wait_until(lambda: publisher.matching_status.matching,
                       "the service's subscriber, seen by the rig", timeout=5)
            labels = service.declare_publisher(session_key(one, "labels"))
            wait_until(lambda: labels.matching_status.matching,
                       "the rig's subscriber, seen by the service", timeout=5)
            forger.put(session_key(one, "labels"), b"forged labels")
            visitor.put(session_key(one, "samples"), b"a visitor's rows")
            time.sleep(SETTLE_S)
            publisher.put(b"rows")
            labels.put(b"labels")
            service.put(session_key(one, "feedback"), b"feedback")
            service.put("mdssb/elsewhere", b"other")
            wait_until(lambda: samples and all(events), "the rig's traffic", timeout=5)
            time.sleep(SETTLE_S)
        assert samples == [(session_key(one, "samples"), b"rows")]
        assert events == [[(session_key(one, "labels"), b"labels")],
                          [(session_key(one, "feedback"), b"feedback")]]
        assert spied == [[], [], [], []] and visited == []
        # The rules name keys, not sessions: any rig may follow every session's labels.
        # Keeping a session's payloads to its rig is the sealing's job (docs/live.md).
        with rig(tmp_path, listen, transport=usrpwd("rig-02", "pw2")) as other:
            followed = collect(other, session_key("*", "labels"))
            wait_until(lambda: labels.matching_status.matching, "a subscriber", timeout=5)
            time.sleep(SETTLE_S)
            labels.put(b"more labels")
            wait_until(lambda: followed, "another rig's labels", timeout=5)


def test_the_documented_ros_rules_keep_each_bridge_to_its_own_rig_keys(tmp_path):
    """docs/ros2.md: a bridge's CDR cannot be sealed; the access control lets rig 01's
    user, and no other, publish on rig 01's keys, and no rig follow another's."""
    rules = json.loads(zenoh.Config.from_json5(documented("service-ros.json5", tmp_path,
                                                          ROS_DOCS)).get_json("access_control"))
    listen = loopback()
    pose, other = "rig-01/lbr/state/pose", "rig-02/ft/wrench"
    transport = users(tmp_path, rig_01="pw1", rig_02="pw2", visitor="pw3")
    with router(tmp_path, listen, transport=transport, access_control=rules) as service:
        got = [collect(service, pose), collect(service, other)]
        with rig(tmp_path, listen, transport=usrpwd("rig-01", "pw1")) as one, \
                rig(tmp_path, listen, transport=usrpwd("rig-02", "pw2")) as two, \
                rig(tmp_path, listen, transport=usrpwd("visitor", "pw3")) as visitor, \
                rig(tmp_path, listen, transport=usrpwd("rig-02", "pw2")) as spy:
            # A session's own puts reach its own subscribers; these listen on others'.
            spied = [collect(spy, "rig-01/**"), collect(one, other), collect(spy, "**")]
            publisher = one.declare_publisher(pose)
            wait_until(lambda: publisher.matching_status.matching,
                       "the service's subscriber, seen by the bridge", timeout=5)
            two.put(pose, b"forged by rig 02")
            visitor.put(pose, b"forged by a visitor")
            time.sleep(SETTLE_S)
            publisher.put(b"cdr of rig 01")
            two.put(other, b"cdr of rig 02")
            wait_until(lambda: all(got), "both bridges' messages", timeout=5)
            time.sleep(SETTLE_S)
    assert got == [[(pose, b"cdr of rig 01")], [(other, b"cdr of rig 02")]]
    assert spied == [[], [], []]


# -- TLS -----------------------------------------------------------------------------------

def test_tls_lets_in_only_a_rig_that_trusts_the_ca(tmp_path):
    certificates(tmp_path)
    (tmp_path / "other").mkdir()
    certificates(tmp_path / "other", "other-ca")
    (tmp_path / "misnamed").mkdir()
    certificates(tmp_path / "misnamed", names=("mdssb.example.org",))
    listen = loopback("tls")
    server = {"listen_certificate": str(tmp_path / "server.pem"),
              "listen_private_key": str(tmp_path / "server.key")}
    with router(tmp_path, listen, transport={"link": {"tls": server}}) as service:
        got = collect(service, "mdssb/**")
        for host in ("127.0.0.1", "localhost"):  # the names the certificate has
            trusting = {"link": {"tls": {"root_ca_certificate": str(tmp_path / "ca.pem")}}}
            with rig(tmp_path, listen.replace("127.0.0.1", host), transport=trusting) as good:
                good.put("mdssb/tls", host.encode())
                wait_until(lambda h=host: (("mdssb/tls", h.encode()) in got),
                           "a message over TLS", timeout=5)
        other = str(tmp_path / "other" / "other-ca.pem")
        for transport in ({"link": {"tls": {"root_ca_certificate": other}}}, {}):
            with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
                rig(tmp_path, listen, transport=transport)
    # A certificate from the CA the rig trusts, for a name other than the one it dials.
    misnamed, listen = tmp_path / "misnamed", loopback("tls")
    with router(tmp_path, listen, transport={"link": {"tls": {
            "listen_certificate": str(misnamed / "server.pem"),
            "listen_private_key": str(misnamed / "server.key")}}}):
        with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
            rig(tmp_path, listen, transport={"link": {"tls": {
                "root_ca_certificate": str(misnamed / "ca.pem")}}})


def test_mutual_tls_needs_a_rig_certificate_from_the_ca(tmp_path):
    certificates(tmp_path)
    listen, ca = loopback("tls"), str(tmp_path / "ca.pem")
    server = {"listen_certificate": str(tmp_path / "server.pem"),
              "listen_private_key": str(tmp_path / "server.key"),
              "enable_mtls": True, "root_ca_certificate": ca}
    with router(tmp_path, listen, transport={"link": {"tls": server}}) as service:
        got = collect(service, "mdssb/**")
        with rig(tmp_path, listen, transport={"link": {"tls": {
                "root_ca_certificate": ca, "enable_mtls": True,
                "connect_certificate": str(tmp_path / "client.pem"),
                "connect_private_key": str(tmp_path / "client.key")}}}) as good:
            good.put("mdssb/mtls", b"hello")
            wait_until(lambda: got, "a message over mutual TLS", timeout=5)
        with pytest.raises(zenoh.ZError, match="Unable to connect to any of"):
            rig(tmp_path, listen, transport={"link": {"tls": {"root_ca_certificate": ca}}})


# -- the largest message ---------------------------------------------------------------------

def test_a_message_over_the_limit_never_arrives_and_the_next_one_does(tmp_path):
    listen, key = loopback(), session_key(str(uuid.uuid4()), "samples")
    # The limit is Zenoh's, on the link. Shared memory is on at the sender: with it on
    # here too, the 8 MB payload would come in shared memory, past the limit, once the
    # first payload had set shared memory up (the 64 MiB one is over the sender's pool).
    sizes = [MAX_PAYLOAD_BYTES + OVERHEAD, 8_000_000, 64 * MiB, 1000]
    with zenoh.open(zenoh_config("router", [listen], [])) as service:
        got = collect(service, SAMPLES_KEYS)
        with published(listen, key, sizes):
            wait_until(lambda: len(got) == 2, "the messages within the limit", timeout=20)
            time.sleep(SETTLE_S)
    assert [len(payload) for _, payload in got] == [sizes[0], sizes[-1]]


# -- the service with the documented set-up -----------------------------------------------

def peak_rss(pid: int) -> int:
    """The peak resident memory of a process, in bytes."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmHWM")


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    """`mdssb serve` on TLS with the documented service.json5, and the documented
    rig.json5 for its rigs; a library stored before it starts."""
    folder = certificates(tmp_path_factory.mktemp("secured"))
    (folder / "service.json5").write_text(documented("service.json5", folder))
    rig_file = folder / "rig.json5"
    rig_file.write_text(documented("rig.json5", folder))
    own = json.loads(zenoh.Config.from_file(str(rig_file)).get_json("transport/auth/usrpwd"))
    (folder / "rigs.txt").write_text(f"{own['user']}:{own['password']}\n")
    wrong = folder / "wrong.json5"
    wrong.write_text(rig_file.read_text().replace(own["password"], "not the password"))
    data = folder / "data"
    with TestClient(create_app(Settings(data_dir=data, workers=0, tokens="")),
                    base_url="http://127.0.0.1") as client:
        library_id = expert_library(client, n=8)
    port, endpoint = free_port(), loopback("tls")
    with open(folder / "service.log", "a") as log:
        process = start_service(data, port, workers=0, log=log, args=(
            "--zenoh-listen", endpoint, "--zenoh-config", str(folder / "service.json5")))
    try:
        yield SimpleNamespace(url=f"http://127.0.0.1:{port}", endpoint=endpoint,
                              process=process, library_id=library_id, rig_file=rig_file,
                              wrong=wrong, service_file=folder / "service.json5")
    finally:
        kill_all(process)


def test_a_rig_streams_a_session_through_the_documented_setup(secured):
    e = synthetic.extraction(11, seed=41, duration_s=5.0)
    with Client(secured.url) as client:
        with StudentSession(client, library_id=secured.library_id, tooth=11,
                            student="secured-rig", zenoh_config=secured.rig_file,
                            lookahead_s=0.5) as live:
            assert live.endpoint == secured.endpoint
            for lo, hi in paced(e.t, 20, 0.0):
                live.send(e.t[lo:hi], e.position[lo:hi], e.quaternion[lo:hi],
                          e.force[lo:hi], e.torque[lo:hi])
            final = live.end()
    assert final.state == "ended" and final.counts.stored == len(e.t)
    segments = [ev for ev in live.received if ev["type"] == "segment"]
    assert [ev["segment"] for ev in segments] == list(range(len(segments)))
    assert [ev["cluster"] for ev in segments] == final.labels["segment_labels"]
    assert len(segments) >= 4 and live.received[-1]["type"] == "ended"
    assert live.feedback["type"] == "feedback"


def test_the_documented_service_file_refuses_a_plain_tcp_endpoint(secured):
    settings = Settings(zenoh_listen=loopback(), zenoh_config=secured.service_file)
    with pytest.raises(RuntimeError, match="could not open .*Unsupported protocol: tcp"):
        Transport(settings, Busy()).open()


def test_a_rig_with_a_wrong_password_cannot_connect_to_the_service(secured):
    with Client(secured.url) as client:
        live = StudentSession(client, library_id=secured.library_id, tooth=11,
                              student="wrong-rig", zenoh_config=secured.wrong)
        with pytest.raises(ConnectionFailed, match="Unable to connect to any of"):
            live.start(timeout=1.0)
        live.close()
        assert client.end_session(live.id).counts.received == 0


def test_the_service_takes_no_message_over_its_limit_from_a_rig(secured):
    def stats() -> dict:
        return httpx.get(f"{secured.url}/v1/live", timeout=10).json()["stats"]

    before, peak = stats(), peak_rss(secured.process.pid)
    sizes = [64 * MiB] * 3 + [MAX_PAYLOAD_BYTES + OVERHEAD, 1000]
    with published(secured.endpoint, session_key(str(uuid.uuid4()), "samples"), sizes,
                   base=secured.rig_file):
        wait_until(lambda: stats()["messages"] >= before["messages"] + 2,
                   "the messages within the limit", timeout=20)
        time.sleep(SETTLE_S)
    after = stats()
    assert after["messages"] - before["messages"] == 2
    assert after["unknown_session_messages"] - before["unknown_session_messages"] == 2
    # Zenoh's 1 GiB default: +64 MiB reassembled, and as much again copied, per message.
    assert peak_rss(secured.process.pid) - peak < 32 * MiB
