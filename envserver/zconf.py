"""Zenoh configuration: the project's default file, endpoints from the command line.

The default is `schemas/zenoh/peer-loopback.json5` (peer mode, no multicast scouting, a 1 s
transport lease so a dead peer is noticed fast). A `--zenoh-config FILE` replaces it; endpoints
given explicitly still override the file's, so one file can serve many ports.

`python -m envserver.zconf acl --env PREFIX=CN[,CN...]` writes a TLS server configuration whose
access control gives each env to its certificate names (docs/SECURITY.md).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import zenoh

import envserver
from envserver import errors

DEFAULT_CONFIG = Path(envserver.__file__).resolve().parents[1] / "schemas" / "zenoh" / "peer-loopback.json5"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def make_config(
    config_file: str | Path | None = None,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
) -> zenoh.Config:
    """A zenoh.Config from `config_file` (default: the project's), with endpoints replaced when given."""
    path = Path(config_file) if config_file is not None else DEFAULT_CONFIG
    if not path.is_file():
        raise FileNotFoundError(f"Zenoh config {path} not found; pass --zenoh-config FILE or reinstall the repo")
    conf = zenoh.Config.from_file(str(path))
    # A string is one endpoint, not a list of characters; other types are refused with an example.
    listen, connect = errors.endpoint_list(listen, "listen"), errors.endpoint_list(connect, "connect")
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


# -- access control bound to certificate names (docs/SECURITY.md) ------------------------------

TLS_SERVER_TEMPLATE = DEFAULT_CONFIG.with_name("tls-server.json5")
ACL_START = re.compile(r"^  access_control: \{", re.MULTILINE)  # the template's block that the generator replaces
_IDENTITY = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def _identity(name: str) -> str:
    # The common name is also the client id, which the protocol keeps to one key chunk (PROTOCOL.md
    # §6): a name that is not one could never declare the token its rule allows.
    if not _IDENTITY.fullmatch(name):
        raise ValueError(f"identity {name!r}: a certificate common name that is also a client id, {_IDENTITY.pattern}")
    return name


def _rule(rule_id: str, flow: str, messages: list[str], keys: list[str]) -> dict:
    return {"id": rule_id, "flows": [flow], "messages": messages, "key_exprs": keys, "permission": "allow"}


def acl(envs: dict[str, list[str]]) -> dict:
    """Zenoh's `access_control` block giving each env prefix to its certificate identities.

    An identity may query its envs, watch their `alive` tokens, and declare a liveliness token
    only at `PREFIX/clients/<its common name>` (and `PREFIX/<i>/clients/...` of a vectorised
    server), so no certificate can declare, and then withdraw, another client's token. Allow rules
    only: Zenoh lets a message through when an allow rule's key includes the message's key, so a
    wildcard token such as `PREFIX/clients/*` matches no rule and is dropped too.
    """
    rules: list[dict] = []
    policies: dict[str, list[str]] = {}  # identity -> its rule ids, in the order identities are named
    for prefix, identities in envs.items():
        if not prefix or prefix != prefix.strip("/") or any(c in prefix for c in "*$?#"):
            raise ValueError(f"env prefix {prefix!r}: key chunks without wildcards, like rlenv/env-a")
        if not identities:
            raise ValueError(f"env {prefix}: name at least one identity")
        common = [f"{prefix} requests", f"{prefix} answers", f"{prefix} alive"]
        rules.append(_rule(common[0], "ingress", ["query", "declare_liveliness_subscriber"], [f"{prefix}/**"]))
        rules.append(_rule(common[1], "egress", ["reply", "declare_queryable"], [f"{prefix}/**"]))
        # Of all tokens only the server's go out, so clients sharing an env do not see each other's.
        rules.append(_rule(common[2], "egress", ["liveliness_token"], [f"{prefix}/alive", f"{prefix}/*/alive"]))
        for name in map(_identity, identities):
            own = f"{prefix} token of {name}"
            rules.append(
                _rule(own, "ingress", ["liveliness_token"], [f"{prefix}/clients/{name}", f"{prefix}/*/clients/{name}"])
            )
            policies.setdefault(name, []).extend([*common, own])
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        # A subject is the common name of a client certificate that TLS has already verified.
        "subjects": [{"id": name, "cert_common_names": [name]} for name in policies],
        "policies": [{"rules": ids, "subjects": [name]} for name, ids in policies.items()],
    }


def _json5_block(block: dict) -> str:
    # One rule, subject or policy per line, so that a generated file reads like the template.
    lines = ["  access_control: {"]
    for key, value in block.items():
        if isinstance(value, list):
            lines += [f"    {key}: ["] + [f"      {json.dumps(item)}," for item in value] + ["    ],"]
        else:
            lines.append(f"    {key}: {json.dumps(value)},")
    return "\n".join([*lines, "  },", "}", ""])


def with_acl(envs: dict[str, list[str]], template: str | Path = TLS_SERVER_TEMPLATE) -> str:
    """The server template's text with its ACL block (its last key) replaced by `acl(envs)`."""
    text = Path(template).read_text()
    found = ACL_START.search(text)
    if found is None:
        raise ValueError(f"{template}: no line '  access_control: {{' to replace (the ACL block must come last)")
    block = acl(envs)
    out = text[: found.start()] + _json5_block(block)
    read = json.loads(zenoh.Config.from_json5(out).get_json("access_control"))
    for entry in read["subjects"] + read["policies"]:  # Zenoh fills in the fields left out as null
        for key in [k for k, v in entry.items() if v is None]:
            del entry[key]
    if read != block:
        raise ValueError(f"{template}: Zenoh reads the generated access control differently")
    return out


def acl_main(argv: list[str] | None = None) -> int:
    import argparse

    p = argparse.ArgumentParser(
        prog="python -m envserver.zconf",
        description="Write a TLS server config whose access control gives each env to its certificate identities "
        "(docs/SECURITY.md). Identity X may declare a liveliness token only at PREFIX/clients/X: start its clients "
        "with --client-id X.",
    )
    p.add_argument("command", choices=["acl"])
    p.add_argument(
        "--env",
        action="append",
        required=True,
        metavar="PREFIX=CN[,CN...]",
        help="an env prefix and the certificate common names that may use it (repeatable)",
    )
    p.add_argument("--template", default=str(TLS_SERVER_TEMPLATE), help="the config whose ACL block is replaced")
    p.add_argument("--out", help="file to write (default: stdout)")
    args = p.parse_args(argv)
    envs: dict[str, list[str]] = {}
    for item in args.env:
        prefix, eq, names = item.partition("=")
        if not eq:
            p.error(f"--env {item!r}: give PREFIX=CN[,CN...]")
        envs.setdefault(prefix, []).extend(n for n in names.split(",") if n)
    try:
        text = with_acl(envs, args.template)
    except ValueError as exc:
        p.error(str(exc))
    if args.out:
        Path(args.out).write_text(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(acl_main())
