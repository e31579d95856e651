"""TLS with mutual authentication and access control: schemas/zenoh/tls-*.json5, docs/SECURITY.md.

Certificates are made here with the `openssl` CLI: a CA; the server's (CN envserver, SAN localhost
and 127.0.0.1); agent-a's and agent-b's; and an agent-a signed by another CA. Two servers run the
shipped server config, with only its certificate paths filled in: `rlenv/env-a`, which its access
control opens to agent-a only, and `rlenv/env-b`, open to agent-b only. A third, `rlenv/shared`,
runs the config that `python -m envserver.zconf acl` writes for an env given to both. Clients run
the shipped client config pointed at one certificate directory or another.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from envserver import launch, zconf
from envserver.client import RemoteEnv
from envserver.client.connection import Connection
from envserver.errors import ProtocolError
from envserver.wire import protocol

REPO = Path(__file__).resolve().parents[2]
TEMPLATES = REPO / "schemas" / "zenoh"
AGENT = Path(os.environ.get("AGENT_BIN", REPO / "target" / "release" / "agent"))
WAIT_S = 4.0  # how long a client looks for an env it must not reach
EC = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes", "-days", "2")
SERVER_EXT = (
    "basicConstraints=critical,CA:FALSE\nextendedKeyUsage=serverAuth\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n"
)
CLIENT_EXT = "basicConstraints=critical,CA:FALSE\nextendedKeyUsage=clientAuth\n"
PROBE = "rlenv_probe"  # a module on the servers' path that leaves a file behind if it is ever imported


def openssl(*args: object) -> None:
    subprocess.run(["openssl", *map(str, args)], check=True, capture_output=True, timeout=60)


def make_ca(d: Path) -> Path:
    d.mkdir(parents=True)
    ca = ("-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign")
    openssl("req", "-x509", *EC, *ca, "-subj", f"/CN={d.name}", "-keyout", d / "ca.key", "-out", d / "ca.pem")
    return d


def issue(ca: Path, out: Path, cn: str, ext: str) -> None:
    """`out/<cn>.pem` and `out/<cn>.key`, signed by the CA of directory `ca`."""
    out.mkdir(exist_ok=True)
    key, csr, pem, extfile = (out / f"{cn}{suffix}" for suffix in (".key", ".csr", ".pem", ".ext"))
    extfile.write_text(ext)
    openssl("req", "-new", *EC, "-subj", f"/CN={cn}", "-keyout", key, "-out", csr)
    signer = ("-CA", ca / "ca.pem", "-CAkey", ca / "ca.key", "-days", 2, "-extfile", extfile)
    openssl("x509", "-req", "-in", csr, *signer, "-out", pem)


def filled(template: str, certs: Path, out: Path, edits: dict[str, str] | None = None, drop: tuple = ()) -> Path:
    """A shipped config with its `certs/` paths pointing into `certs`, exact text edits made and
    the lines containing any of `drop` left out."""
    text = (TEMPLATES / template).read_text().replace('"certs/', f'"{certs}/')
    for old, new in (edits or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    out.write_text("".join(line for line in text.splitlines(True) if not any(d in line for d in drop)))
    return out


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, Path]:
    """Client configs by name: agent-a, agent-b, rogue (agent-a signed by another CA), nocert; and the server's."""
    assert shutil.which("openssl"), "these tests make their certificates with the openssl CLI (apt install openssl)"
    root = tmp_path_factory.mktemp("pki")
    certs = make_ca(root / "certs")
    issue(certs, certs, "envserver", SERVER_EXT)
    issue(certs, certs, "agent-a", CLIENT_EXT)
    issue(certs, certs, "agent-b", CLIENT_EXT)
    rogue = root / "rogue"  # trusts the real CA (so it would accept the server) but holds another CA's agent-a
    issue(make_ca(root / "rogue-ca"), rogue, "agent-a", CLIENT_EXT)
    shutil.copy(certs / "ca.pem", rogue / "ca.pem")
    nocert = root / "nocert"
    nocert.mkdir()
    shutil.copy(certs / "ca.pem", nocert / "ca.pem")
    return {
        "server": filled("tls-server.json5", certs, root / "server.json5"),
        "agent-a": filled("tls-client.json5", certs, root / "agent-a.json5"),
        "agent-b": filled("tls-client.json5", certs, root / "agent-b.json5", {"/agent-a.": "/agent-b."}),
        "rogue": filled("tls-client.json5", rogue, root / "rogue.json5"),
        "nocert": filled(
            "tls-client.json5",
            nocert,
            root / "nocert.json5",
            {"enable_mtls: true": "enable_mtls: false"},
            drop=("connect_certificate", "connect_private_key"),
        ),
    }


@pytest.fixture(scope="module")
def probe(tmp_path_factory) -> tuple[dict, Path]:
    """(environment of the servers, marker): importing PROBE or calling anything in it writes the marker."""
    d = tmp_path_factory.mktemp("probe")
    marker = d / "imported"
    (d / f"{PROBE}.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).write_text('imported')\n\n\n"
        f"def system(*args, **kwargs):\n    pathlib.Path({str(marker)!r}).write_text('called')\n\n\nProbe = system\n"
    )
    path = os.pathsep.join(p for p in (str(d), os.environ.get("PYTHONPATH")) if p)
    return {"PYTHONPATH": path}, marker


@pytest.fixture(scope="module")
def servers(pki, probe):
    """{"env-a": endpoint, "env-b": endpoint}: one server per env on the same TLS config."""
    started, endpoints = [], {}
    try:
        for name in ("env-a", "env-b"):
            endpoints[name] = f"tls/127.0.0.1:{launch.free_port()}"
            argv = ["serve", "py_envs/Mock-v0", "--key", f"rlenv/{name}", "--zenoh-config", pki["server"]]
            started.append(launch.start([*map(str, argv), "--listen", endpoints[name]], env=probe[0]))
        yield endpoints
    finally:
        for proc in started:
            launch.stop(proc)


def seen(config: Path, prefix: str, endpoint: str, within_s: float = WAIT_S) -> set[str]:
    """What a client with `config` gets within `within_s`, looking as the real clients do: "link"
    (a transport to the server), "alive" (the server's token, through a liveliness subscriber)
    and "spec" (a reply to a spec query)."""
    got: set[str] = set()
    try:
        session = zenoh.open(zconf.make_config(config, None, [endpoint]))
    except zenoh.ZError:  # a client-mode session fails here when it gets no link
        return got
    try:
        on_alive = zenoh.handlers.Callback(lambda _: got.add("alive"), indirect=False)
        session.liveliness().declare_subscriber(f"{prefix}/alive", on_alive, history=True)
        query = protocol.pack({"v": 1})
        deadline = time.monotonic() + within_s
        while not {"link", "alive", "spec"} <= got and time.monotonic() < deadline:
            if any(session.info.peers_zid()) or any(session.info.routers_zid()):
                got.add("link")
            if any(r.ok is not None for r in session.get(f"{prefix}/spec", payload=query, timeout=0.5)):
                got.add("spec")
            time.sleep(0.1)
        return set(got)
    finally:
        session.close()


@pytest.mark.parametrize(
    ("client", "env", "expected"),
    [
        ("agent-a", "env-a", {"link", "alive", "spec"}),
        ("agent-b", "env-b", {"link", "alive", "spec"}),
        ("agent-a", "env-b", {"link"}),  # a valid certificate, but the access control gives it env-a only
        ("agent-b", "env-a", {"link"}),
        ("rogue", "env-a", set()),  # a certificate from another CA: the server refuses the TLS link
        ("nocert", "env-a", set()),  # no certificate: mutual TLS refuses the link as well
    ],
)
def test_only_a_certified_client_of_its_own_env_reaches_it(pki, servers, client, env, expected):
    # A client that can reach the env sees it at once; one that cannot is given WAIT_S to.
    assert seen(pki[client], f"rlenv/{env}", servers[env], 10.0 if "spec" in expected else WAIT_S) == expected


@pytest.mark.parametrize("client", ["agent-a", "rogue", "nocert"])
def test_in_client_mode_a_refused_certificate_fails_at_once(pki, servers, client, tmp_path):
    config = tmp_path / "client-mode.json5"
    config.write_text(pki[client].read_text().replace('mode: "peer"', 'mode: "client"'))
    started = time.monotonic()
    expected = {"link", "alive", "spec"} if client == "agent-a" else set()
    assert seen(config, "rlenv/env-a", servers["env-a"], 10.0) == expected
    assert time.monotonic() - started < 5.0


def test_a_valid_client_acquires_resets_and_steps_over_tls(pki, servers):
    env = RemoteEnv("rlenv/env-a", [servers["env-a"]], client="agent-a", zenoh_config=str(pki["agent-a"]))
    try:
        obs, _ = env.reset(seed=3)
        assert obs["image"].shape == (4, 4, 3)
        _, reward, _, _, _ = env.step(np.zeros(2, np.float32))
        assert np.isfinite(reward)
        assert env.status().holder == "agent-a"
    finally:
        env.close()


def test_the_server_sees_a_valid_clients_liveliness_token(pki, servers):
    """The client's token passes the access control: when it goes, its lease ends (not after the 10 s ttl)."""
    config, endpoint = str(pki["agent-a"]), servers["env-a"]
    holder, watcher = Connection("rlenv/env-a", [endpoint], config), Connection("rlenv/env-a", [endpoint], config)
    try:
        token = holder.session.liveliness().declare_token("rlenv/env-a/clients/agent-a")
        time.sleep(0.5)  # let the token reach the server, so that its going is seen
        holder.request("acquire", {"v": 1, "client": "agent-a"})
        assert watcher.request("status", {"v": 1})["holder"] == "agent-a"
        token.undeclare()
        deadline = time.monotonic() + 5.0
        while watcher.request("status", {"v": 1})["holder"] is not None:
            assert time.monotonic() < deadline, "the lease outlived its holder's token"
            time.sleep(0.1)
    finally:
        holder.close()
        watcher.close()


@pytest.mark.skipif(not AGENT.is_file(), reason=f"no agent binary at {AGENT} (set AGENT_BIN)")
@pytest.mark.parametrize("client", ["agent-a", "nocert"])
def test_the_rust_agent_reads_the_spec_over_tls_only_with_a_valid_certificate(pki, servers, client):
    argv = [AGENT, "spec", "--env", "rlenv/env-a", "--zenoh-config", pki[client], "--connect", servers["env-a"]]
    argv += ["--connect-timeout", 10 if client == "agent-a" else WAIT_S]
    done = subprocess.run(list(map(str, argv)), capture_output=True, text=True, timeout=60)
    if client == "agent-a":
        assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
        assert json.loads(done.stdout)["name"] == "py_envs/Mock-v0"
    else:
        assert done.returncode != 0
        assert "py_envs/Mock-v0" not in done.stdout


def test_request_fields_are_never_executed_or_imported(pki, servers, probe, tmp_path):
    """The env and its kwargs come from the server's command line only; request fields are data."""
    env, marker = probe
    subprocess.run([sys.executable, "-c", f"import {PROBE}"], env={**os.environ, **env}, check=True, timeout=60)
    assert marker.read_text() == "imported"  # the servers could import it: it is on their path
    marker.unlink()
    shell = tmp_path / "shell-ran"
    bait = {
        "entry_point": f"{PROBE}:Probe",
        "env": f"{PROBE}:Probe",
        "env_kwargs": {"entry_point": f"{PROBE}:system"},
        "module": PROBE,
        "code": f"__import__({PROBE!r}).system()",
        "os": "os:system",
        "cmd": f"touch {shell}; $(touch {shell})",
        "ext": msgpack.ExtType(1, PROBE.encode()),
    }
    conn = Connection("rlenv/env-a", [servers["env-a"]], str(pki["agent-a"]))
    try:
        for verb in ("spec", "status"):
            conn.request(verb, {"v": 1, **bait})
        with pytest.raises(ProtocolError):  # not a client id: refused, not resolved
            conn.request("acquire", {"v": 1, "client": f"{PROBE}:Probe"})
        lease = conn.request("acquire", {"v": 1, "client": PROBE, **bait})["lease"]  # a name, nothing more
        reset = conn.request("reset", {"v": 1, "lease": lease, "rid": "r1", "seed": 1, "options": bait, **bait})
        action = {"dtype": "float32", "shape": [2], "data": np.zeros(2, np.float32).tobytes()}
        step = {"v": 1, "lease": lease, "episode": reset["episode"], "t": 0, "action": action, **bait}
        assert conn.request("step", step)["t"] == 1
        conn.request("release", {"v": 1, "lease": lease, **bait})
    finally:
        conn.close()
    assert not marker.exists() and not shell.exists()


# -- client ids bound to certificate names (`python -m envserver.zconf acl`) --------------------


def test_the_shipped_server_acl_is_what_the_generator_writes():
    shipped = (TEMPLATES / "tls-server.json5").read_text()
    assert zconf.with_acl({"rlenv/env-a": ["agent-a"], "rlenv/env-b": ["agent-b"]}) == shipped


@pytest.mark.parametrize(
    "envs",
    [{"rlenv/x": ["agent a"]}, {"rlenv/x": ["a/b"]}, {"rlenv/x": ["*"]}, {"rlenv/*": ["agent-a"]}, {"rlenv/x": []}],
)
def test_the_generator_refuses_names_that_are_not_client_ids_and_wildcard_envs(envs):
    with pytest.raises(ValueError):
        zconf.acl(envs)


@pytest.fixture(scope="module")
def shared(pki, tmp_path_factory) -> dict[str, tuple[str, str]]:
    """{"bound": (prefix, endpoint), "open": ...}: an env given to agent-a and agent-b, with the
    generator's config as written by its CLI, and a control whose token rules allow any key under
    the prefix, as the template's did before tokens were bound to names."""
    d = tmp_path_factory.mktemp("shared")
    certs = pki["server"].parent / "certs"
    generated = d / "generated.json5"
    argv = ["-m", "envserver.zconf", "acl", "--env", "rlenv/shared=agent-a,agent-b", "--out", generated]
    argv += ["--env", "rlenv/open=agent-a,agent-b"]
    subprocess.run([sys.executable, *map(str, argv)], check=True, timeout=60, cwd=REPO)
    text = generated.read_text().replace('"certs/', f'"{certs}/')
    (d / "bound.json5").write_text(text)
    for name in ("agent-a", "agent-b"):
        one = f'"rlenv/open/clients/{name}", "rlenv/open/*/clients/{name}"'
        assert one in text
        text = text.replace(one, '"rlenv/open/**"')
    (d / "open.json5").write_text(text)
    started, out = [], {}
    try:
        for kind, prefix in (("bound", "rlenv/shared"), ("open", "rlenv/open")):
            endpoint = f"tls/127.0.0.1:{launch.free_port()}"
            argv = ["serve", "py_envs/Mock-v0", "--key", prefix, "--zenoh-config", d / f"{kind}.json5"]
            started.append(launch.start([*map(str, argv), "--listen", endpoint]))
            out[kind] = (prefix, endpoint)
        yield out
    finally:
        for proc in started:
            launch.stop(proc)


def holder_within(conn: Connection, expected: str | None, within_s: float) -> str | None:
    """The env's holder once it is `expected`, or what it is after `within_s`."""
    deadline = time.monotonic() + within_s
    while (holder := conn.request("status", {"v": 1})["holder"]) != expected and time.monotonic() < deadline:
        time.sleep(0.1)
    return holder


@pytest.mark.parametrize(("server", "ended"), [("bound", False), ("open", True)])
def test_another_certificate_cannot_end_a_lease_with_a_token_under_the_holders_id(pki, shared, server, ended):
    prefix, endpoint = shared[server]
    a = Connection(prefix, [endpoint], str(pki["agent-a"]))
    b = Connection(prefix, [endpoint], str(pki["agent-b"]))
    try:
        lease = a.request("acquire", {"v": 1, "client": "agent-a"})["lease"]  # agent-a declares no token here
        forged = b.session.liveliness().declare_token(f"{prefix}/clients/agent-a")
        time.sleep(0.5)  # time for the token to reach the server, had it been let through
        forged.undeclare()
        # The control shows what the rule prevents: there the server takes the forged token's
        # going for agent-a's and ends its lease.
        assert holder_within(b, None, 2.0) == (None if ended else "agent-a")
        if not ended:
            a.request("release", {"v": 1, "lease": lease})
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize(("server", "ended"), [("bound", True), ("open", False)])
def test_another_certificate_cannot_keep_a_gone_holders_lease_alive(pki, shared, server, ended):
    prefix, endpoint = shared[server]
    a = Connection(prefix, [endpoint], str(pki["agent-a"]))
    b = Connection(prefix, [endpoint], str(pki["agent-b"]))
    try:
        token = a.session.liveliness().declare_token(f"{prefix}/clients/agent-a")
        forged = b.session.liveliness().declare_token(f"{prefix}/clients/agent-a")
        time.sleep(0.5)
        a.request("acquire", {"v": 1, "client": "agent-a"})
        token.undeclare()  # agent-a goes; on the control, agent-b's token under its id stands in for it
        assert holder_within(b, None, 2.0) == (None if ended else "agent-a")
        forged.undeclare()
        assert holder_within(b, None, 5.0) is None
    finally:
        a.close()
        b.close()


def test_the_client_id_of_a_request_is_not_bound_the_documented_limit(pki, shared):
    """SECURITY.md, "Client ids in requests": no queryable learns which link a query came on, so on
    a shared env agent-b's acquire as agent-a gets agent-a's lease. Binding it needs the id in the
    key, a protocol change; this test says so until that is made."""
    prefix, endpoint = shared["bound"]
    a = Connection(prefix, [endpoint], str(pki["agent-a"]))
    b = Connection(prefix, [endpoint], str(pki["agent-b"]))
    try:
        lease = a.request("acquire", {"v": 1, "client": "agent-a"})["lease"]
        assert b.request("acquire", {"v": 1, "client": "agent-a"})["lease"] == lease
        a.request("release", {"v": 1, "lease": lease})
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize("name", ["agent-a", "agent-b"])
def test_each_identity_of_a_shared_env_uses_it_and_its_own_token_ends_its_lease(pki, shared, name):
    prefix, endpoint = shared["bound"]
    env = RemoteEnv(prefix, [endpoint], client=name, zenoh_config=str(pki[name]))
    try:
        env.reset(seed=1)
        env.step(np.zeros(2, np.float32))
        assert env.status().holder == name
    finally:
        env.close()
    holder = Connection(prefix, [endpoint], str(pki[name]))
    try:
        token = holder.session.liveliness().declare_token(f"{prefix}/clients/{name}")
        time.sleep(0.5)
        holder.request("acquire", {"v": 1, "client": name})
        token.undeclare()  # as when the client dies: only its token tells the server
        assert holder_within(holder, None, 5.0) is None, "the lease outlived its holder's token"
    finally:
        holder.close()


@pytest.mark.skipif(not AGENT.is_file(), reason=f"no agent binary at {AGENT} (set AGENT_BIN)")
def test_the_rust_agent_runs_episodes_on_a_shared_env_under_its_certificates_name(pki, shared):
    prefix, endpoint = shared["bound"]
    argv = [AGENT, "random", "--env", prefix, "--zenoh-config", pki["agent-b"], "--connect", endpoint]
    argv += ["--client-id", "agent-b", "--episodes", 1]
    done = subprocess.run(list(map(str, argv)), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
