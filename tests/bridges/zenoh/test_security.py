"""TLS and access control from a Zenoh configuration file, on a real `uavform router`
process (certificates made here with openssl): what docs/zenoh.md documents, exercised."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bridges.zenoh import FleetBus, ZenohSettings, free_tcp_port, open_session
from bridges.zenoh.payload import SCHEMA_VERSION, StateMsg
from uavform.errors import LinkError

pytestmark = [
    pytest.mark.zenoh,
    pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl"),
]
REPO = Path(__file__).resolve().parents[3]


def certificates(d: Path) -> None:
    """A CA and a certificate for localhost / 127.0.0.1 signed by it."""

    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    ssl("req", "-x509", *ec, "-keyout", "ca-key.pem", "-out", "ca.pem", "-days", "2",
        "-subj", "/CN=uavform-test-ca")  # fmt: skip
    ssl("req", *ec, "-keyout", "key.pem", "-out", "req.csr", "-subj", "/CN=localhost")
    (d / "ext.cnf").write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\n")
    ssl("x509", "-req", "-in", "req.csr", "-CA", "ca.pem", "-CAkey", "ca-key.pem",
        "-CAcreateserial", "-out", "cert.pem", "-days", "2", "-extfile", "ext.cnf")  # fmt: skip


def state(vid: str, k: int) -> StateMsg:
    return StateMsg(SCHEMA_VERSION, "f", vid, k, k, float(k), *([0.0] * 10))


@pytest.fixture
def router(tmp_path):
    certificates(tmp_path)
    port = free_tcp_port()
    cfg = tmp_path / "router.json5"
    cfg.write_text(json.dumps({
        "transport": {"link": {"tls": {
            "listen_private_key": str(tmp_path / "key.pem"),
            "listen_certificate": str(tmp_path / "cert.pem"),
        }}},
        "access_control": {
            "enabled": True, "default_permission": "allow",
            "rules": [{"id": "no-intruder", "messages": ["put"], "flows": ["ingress", "egress"],
                       "permission": "deny", "key_exprs": ["uavform/f/intruder/**"]}],
            "subjects": [{"id": "everyone", "interfaces": ["lo"]}],
            "policies": [{"rules": ["no-intruder"], "subjects": ["everyone"]}],
        },
    }))  # fmt: skip
    ep = f"tls/127.0.0.1:{port}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "uavform.app.cli", "router", "--zenoh-listen", ep,
         "--zenoh-config", str(cfg)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert line.startswith("uavform router: listening on"), proc.stderr.read()
    client_cfg = tmp_path / "client.json5"
    client_cfg.write_text(json.dumps(
        {"transport": {"link": {"tls": {"root_ca_certificate": str(tmp_path / "ca.pem")}}}}
    ))  # fmt: skip
    yield f"tls/localhost:{port}", str(client_cfg)
    proc.terminate()
    proc.wait(timeout=20)


def test_tls_clients_through_the_router_and_access_control_denies_a_key(router):
    ep, client_cfg = router
    settings = ZenohSettings(mode="client", connect=(ep,), listen=(), config_file=client_cfg)
    a, b = open_session(settings), open_session(settings)
    try:
        rx, tx = FleetBus(a, "f", ["lead", "intruder"]), FleetBus(b, "f", ["lead", "intruder"])
        rx.subscribe_states()
        k = 0
        while not rx.wait(lambda: "lead" in rx.latest and rx.latest["lead"][0].seq >= 5, 0.2):
            k += 1
            tx.publish_state(state("intruder", k))  # denied by the router's ACL
            tx.publish_state(state("lead", k))
            assert k < 100, "no state through the TLS router"
        assert "intruder" not in rx.latest and rx.received["state"] >= 5
    finally:
        a.close()
        b.close()


def test_a_client_without_the_ca_cannot_connect(router):
    ep, _ = router
    with pytest.raises(LinkError, match="client"):
        open_session(ZenohSettings(mode="client", connect=(ep,), listen=(), timeout_s=1.0))
