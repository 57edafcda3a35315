"""Zenoh endpoints and session configuration for deployed agents.

An endpoint is ``PROTOCOL/HOST:PORT`` (``tcp/127.0.0.1:7447``,
``tls/robot2.lab:7447``, ``udp/[::1]:7447``, ``quic/...``, ``ws/...``) or
``unixsock-stream/PATH``.  By default agent j listens on loopback only,
``tcp/127.0.0.1:<7447 + j>``, and connects to the default endpoints of its
neighbours, so that M agents on one machine find each other with no
option; agents on other machines need explicit ``--listen`` and
``--connect`` endpoints.  TLS certificates, user/password authentication
and access control come from a Zenoh JSON5 configuration file
(``--config``); ``--listen``/``--connect`` are applied on top of it.
"""

from __future__ import annotations

import ipaddress
import json
import re
from pathlib import Path

import zenoh

from masilc.errors import MasilcError

__all__ = ["parse_endpoint", "default_endpoint", "session_config", "BASE_PORT", "PROTOCOLS"]

PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
#: Agent j's default port is BASE_PORT + j (Zenoh's own default port is 7447).
BASE_PORT = 7447
_HOST = re.compile(r"[A-Za-z0-9]([A-Za-z0-9-]{0,62}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,62}[A-Za-z0-9])?)*\Z")
_MAX_CONFIG_BYTES = 1 << 20


def parse_endpoint(text, option: str = "--listen") -> str:
    """``text`` checked as a Zenoh endpoint (returned unchanged); a clear error otherwise."""
    if not isinstance(text, str) or "/" not in text:
        raise MasilcError(f"{option}: {text!r} is not an endpoint (expected PROTOCOL/HOST:PORT, "
                          "e.g. tcp/127.0.0.1:7447)")
    proto, _, address = text.partition("/")
    if proto not in PROTOCOLS:
        raise MasilcError(f"{option}: {text!r}: unknown protocol {proto!r} (expected one of {', '.join(PROTOCOLS)})")
    address = address.split("#", 1)[0]   # Zenoh's per-endpoint configuration follows '#'
    if proto == "unixsock-stream":
        if not address:
            raise MasilcError(f"{option}: {text!r}: expected unixsock-stream/PATH")
        return text
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise MasilcError(f"{option}: {text!r}: expected HOST:PORT with a port 0..65535")
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            raise MasilcError(f"{option}: {text!r}: {host} is not an IPv6 address") from None
    elif not _HOST.match(host):
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise MasilcError(f"{option}: {text!r}: {host!r} is not a host name or address") from None
    return text


def default_endpoint(agent: int) -> str:
    """Agent ``agent``'s (0-based) default endpoint: loopback, port BASE_PORT + agent."""
    return f"tcp/127.0.0.1:{BASE_PORT + int(agent)}"


def session_config(listen: list[str], connect: list[str], config_file=None):
    """A ``zenoh.Config``: the file's settings (if any), peer mode, these endpoints, no multicast scouting.

    Peers find each other only through the explicit endpoints (multicast and
    gossip scouting are off, so nothing is opened toward other hosts), and
    retry a connection until the other side is up.
    """
    if config_file is not None:
        path = Path(config_file)
        try:
            if not path.is_file() or path.stat().st_size > _MAX_CONFIG_BYTES:
                raise MasilcError(f"--config: {path}: expected a Zenoh JSON5 file of at most 1 MiB")
            cfg = zenoh.Config.from_file(str(path))
        except OSError as exc:
            raise MasilcError(f"--config: {path}: {exc.strerror}") from None
        except zenoh.ZError as exc:
            raise MasilcError(f"--config: {path}: not a valid Zenoh configuration ({_first_line(exc)})") from None
    else:
        cfg = zenoh.Config()
    settings = {"mode": '"peer"', "listen/endpoints": json.dumps(list(listen)),
                "connect/endpoints": json.dumps(list(connect)), "connect/exit_on_failure": "false",
                "connect/retry": "{period_init_ms: 50, period_max_ms: 1000, period_increase_factor: 2}",
                "scouting/multicast/enabled": "false", "scouting/gossip/enabled": "false"}
    if config_file is not None:   # the file decides the mode (client of a router) and scouting
        mode = json.loads(cfg.get_json("mode") or '"peer"')
        settings = {k: v for k, v in settings.items() if not k.startswith(("mode", "scouting"))}
        if mode == "client":
            settings.pop("listen/endpoints")
        if not listen and mode != "client":
            settings.pop("listen/endpoints", None)
        if not connect:
            settings.pop("connect/endpoints")
    for key, value in settings.items():
        try:
            cfg.insert_json5(key, value)
        except zenoh.ZError as exc:
            raise MasilcError(f"zenoh configuration: {key}: {_first_line(exc)}") from None
    return cfg


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
