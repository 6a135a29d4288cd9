"""The rig's Zenoh configuration: `client_config` over a file or a ``zenoh.Config``, and
`StudentSession(zenoh_config=...)` (the service's docs/operations.md, "Securing the live
path"; the end to end test is tests/service/live/test_zenoh_security.py)."""

from __future__ import annotations

import json

import pytest
import zenoh
from mdssb_client import StudentSession
from mdssb_client.live import MAX_MESSAGE_BYTES, client_config, reachable

ENDPOINT = "tls/127.0.0.1:7447"
RIG = """{
  mode: "peer",  // replaced: a rig is a client
  connect: {endpoints: ["tcp/10.9.9.9:7447"]},
  scouting: {multicast: {enabled: true}},
  transport: {
    auth: {usrpwd: {user: "rig-01", password: "pw"}},
    link: {tls: {root_ca_certificate: "/etc/mdssb/zenoh/ca.pem"},
           rx: {max_message_size: 1073741824}},
    shared_memory: {enabled: true},
  },
}"""


def values(config, *keys) -> list:
    return [json.loads(config.get_json(key)) for key in keys]


def test_the_rig_keys_are_set_over_a_file_or_a_config_which_is_not_changed(tmp_path):
    path = tmp_path / "rig.json5"
    path.write_text(RIG)
    given = zenoh.Config.from_json5(RIG)
    for base in (path, str(path), given, None):
        config = client_config(zenoh, ENDPOINT, base)
        assert values(config, "mode", "connect/endpoints", "scouting/multicast/enabled",
                      "transport/link/rx/max_message_size",
                      "transport/shared_memory/enabled") \
            == ["client", [ENDPOINT], False, MAX_MESSAGE_BYTES, False]
        assert values(config, "transport/auth/usrpwd/user",
                      "transport/link/tls/root_ca_certificate") \
            == ([None, None] if base is None else ["rig-01", "/etc/mdssb/zenoh/ca.pem"])
    assert values(given, "mode", "transport/shared_memory/enabled") == ["peer", True]


def test_a_zenoh_config_that_cannot_be_read_is_refused_when_the_session_is_made(tmp_path):
    bad = tmp_path / "bad.json5"
    bad.write_text("{transport: ")
    for path in (tmp_path / "missing.json5", bad):
        with pytest.raises(ValueError, match=f"zenoh_config: {path} is not a Zenoh "
                                             "configuration"):
            StudentSession(None, library_id="lib", tooth=11, student="s", zenoh_config=path)


@pytest.mark.parametrize(("endpoint", "base_url", "expected"), [
    # A service listening on every interface: the host its API was reached at.
    ("tcp/0.0.0.0:7448", "http://10.0.0.5:8000", "tcp/10.0.0.5:7448"),
    ("tls/[::]:7447", "https://mdssb.lab.example", "tls/mdssb.lab.example:7447"),
    ("tcp/0.0.0.0:7447#iface=eth0", "http://[fd00::5]:8000", "tcp/[fd00::5]:7447#iface=eth0"),
    # An address it named is kept, whatever the API's host.
    ("tcp/10.0.0.5:7448", "http://127.0.0.1:8000", "tcp/10.0.0.5:7448"),
    ("tcp/127.0.0.1:7447", "http://localhost:8000", "tcp/127.0.0.1:7447"),
])
def test_a_wildcard_endpoint_is_reached_at_the_host_of_the_api(endpoint, base_url, expected):
    assert reachable(endpoint, base_url) == expected
