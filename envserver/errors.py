"""Typed errors: one class per protocol error code (PROTOCOL.md §6), plus the client-side failures.

A server raises a `ProtocolError` subclass to refuse a request; its `code` and message become the
error reply. A client turns an error reply back into the same class (`error_for`), so callers can
catch `StaleStep` or `NoLease` instead of comparing strings. Messages say what to do next.

`UsageError` and its subclasses are the mistakes of whoever calls us (an endpoint, an env name, a
flag); `endpoint_list` is the endpoint check, here so that the client, the servers and the command
line share it without importing Zenoh.
"""

from __future__ import annotations

import re


class ProtocolError(Exception):
    """An error the protocol names by a code; the reply payload is `{code, message}`."""

    code = "internal"

    def __init__(self, message: str, code: str | None = None):
        super().__init__(message)
        self.message = message
        if code is not None:
            self.code = code

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"


class BadRequest(ProtocolError):
    code = "bad_request"


class UnsupportedVersion(ProtocolError):
    code = "unsupported_version"


class ShapeMismatch(ProtocolError):
    code = "shape_mismatch"


class DtypeMismatch(ProtocolError):
    code = "dtype_mismatch"


class OutOfBounds(ProtocolError):
    code = "out_of_bounds"


class NotFinite(ProtocolError):
    code = "not_finite"


class NoLease(ProtocolError):
    code = "no_lease"


class LeaseHeld(ProtocolError):
    code = "lease_held"


class NotReset(ProtocolError):
    code = "not_reset"


class EpisodeOver(ProtocolError):
    code = "episode_over"


class StaleStep(ProtocolError):
    code = "stale_step"


class Timeout(ProtocolError):
    """The server's env ran past the spec's bound; retrying the same request gets the result."""

    code = "timeout"


class Internal(ProtocolError):
    code = "internal"


ERROR_CLASSES: dict[str, type[ProtocolError]] = {
    cls.code: cls
    for cls in (
        BadRequest,
        UnsupportedVersion,
        ShapeMismatch,
        DtypeMismatch,
        OutOfBounds,
        NotFinite,
        NoLease,
        LeaseHeld,
        NotReset,
        EpisodeOver,
        StaleStep,
        Timeout,
        Internal,
    )
}


def error_for(code: str, message: str) -> ProtocolError:
    """The typed exception for an error reply; an unknown code (a newer server) keeps its code."""
    cls = ERROR_CLASSES.get(code)
    if cls is None:
        return ProtocolError(message, code=code)
    return cls(message)


class ServerGone(ConnectionError):
    """The server's `<prefix>/alive` token disappeared (or never appeared): it is not serving."""


class NoReply(TimeoutError):
    """No reply came within the client's deadline, also after the retries the protocol allows."""


class UsageError(ValueError):
    """Input a person can fix (an argument, a flag, a file), with a message that says how.

    The command line prints it as one line without a traceback: the traceback would show our code,
    not the mistake. A ValueError, so code that catches bad values catches these too.
    """


class BadEndpoint(UsageError, TypeError):
    """An endpoint argument that is neither a Zenoh endpoint string nor a list of them.

    Also a TypeError: a dict or an int where endpoints belong is the caller's type mistake.
    """


ENDPOINT_EXAMPLE = "tcp/127.0.0.1:7447"
# Locators whose address is HOST:PORT; Zenoh only finds a bad port when it opens the link, with a
# message that names no endpoint.
_HOST_PORT = frozenset({"tcp", "udp", "tls", "quic", "ws"})
# Zenoh's link protocols; another would be refused only when the session opens.
_PROTOCOLS = _HOST_PORT | {"unixsock-stream", "unixpipe", "serial", "vsock"}


def endpoint_list(value: object, name: str) -> list[str] | None:
    """`value` as a list of Zenoh endpoints (a single string is one endpoint); None stays None.

    `name` is the argument as the caller wrote it (`connect`, `--listen`), for the message.
    Zenoh itself would take a bare string as the list of its characters and complain about `t`.
    """
    if value is None:
        return None
    if isinstance(value, str):
        value = [value]
    if isinstance(value, (list, tuple)):
        wrong = [(i, type(ep).__name__) for i, ep in enumerate(value) if not isinstance(ep, str)][:1]
        what = f"{value!r:.80} (item {wrong[0][0]} has type {wrong[0][1]})" if wrong else None
    else:
        what = f"{value!r:.80} (type {type(value).__name__})"
    if what is not None:
        raise BadEndpoint(
            f"{name} must be a Zenoh endpoint string or a list of them, like {name}=[{ENDPOINT_EXAMPLE!r}], not {what}"
        )
    for endpoint in value:
        check_endpoint(endpoint, name)
    return list(value)


def check_endpoint(endpoint: str, name: str) -> None:
    """Raises BadEndpoint unless `endpoint` reads PROTOCOL/ADDRESS (with a numeric port where one belongs)."""
    locator = endpoint.split("#", 1)[0].split("?", 1)[0]
    protocol, _, address = locator.partition("/")
    if not protocol or not address:
        raise BadEndpoint(f"{name} {endpoint!r} is not an endpoint: write PROTOCOL/ADDRESS, like {ENDPOINT_EXAMPLE}")
    if protocol not in _PROTOCOLS:
        raise BadEndpoint(
            f"{name} {endpoint!r}: Zenoh has no protocol {protocol!r}; use one of {', '.join(sorted(_PROTOCOLS))}, "
            f"like {ENDPOINT_EXAMPLE}"
        )
    if protocol in _HOST_PORT:
        host, colon, port = address.rpartition(":")
        if not colon or not host or address.endswith("]"):  # [::1] alone: an IPv6 host, no port
            problem = "has no port"
        elif not port.isdigit() or int(port) > 65535:
            problem = f"has port {port!r}, not a number from 0 to 65535"
        else:
            return
        raise BadEndpoint(f"{name} {endpoint!r} {problem}: write {protocol}/HOST:PORT, like {ENDPOINT_EXAMPLE}")


def zenoh_reason(exc: BaseException) -> str:
    """The part of a Zenoh error a person can act on, on one line (no Rust source paths)."""
    text = str(exc)
    quoted = re.search(r'msg: "(.*?)", location', text, re.S)
    if quoted:
        text = quoted.group(1)
    text = re.sub(r"\s+at \S+\.rs:\d+\.?", "", text)
    # A JSON5 syntax error comes as a caret drawing: ` --> LINE:COL`, the line, then `= what`.
    where = re.match(r"\s*-->\s*(\d+):(\d+)", text)
    what = [line.strip()[1:].strip() for line in text.splitlines() if line.strip().startswith("= ")]
    if where and what:
        return f"line {where.group(1)}, column {where.group(2)}: {what[0]}"
    return " ".join(line.strip() for line in text.splitlines() if line.strip())
