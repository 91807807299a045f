"""Opening a Zenoh session from :class:`ZenohSettings` (peer, client or router; endpoints,
scouting, access control and TLS passed through as Zenoh configuration).

The embedded default is a peer on loopback with multicast scouting off: a fleet on one
machine meets through the endpoint its monitor listens on (peers then find each other by
gossip); a fleet across machines makes its agents clients of a router
(``uavform router``, :func:`open_session` with ``mode="router"``).
"""

from __future__ import annotations

import json
import math
import re
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uavform.errors import InvalidValueError, LinkError

MODES = ("peer", "client", "router")
#: a Zenoh locator: protocol/address[?metadata]
ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/[^\s]+$")


@dataclass(frozen=True)
class ZenohSettings:
    """How an agent, a monitor or a router joins the fleet's Zenoh network."""

    mode: str = "peer"
    #: endpoints to connect to (a router, or a peer of the fleet)
    connect: tuple[str, ...] = ()
    #: endpoints to listen on (``tcp/127.0.0.1:0``: a free loopback port)
    listen: tuple[str, ...] = ("tcp/127.0.0.1:0",)
    multicast_scouting: bool = False
    #: a Zenoh JSON5 configuration file read first (access control, TLS, ...)
    config_file: str | None = None
    #: further settings, Zenoh configuration path -> JSON value (e.g.
    #: ``{"transport/link/tls/root_ca_certificate": "ca.pem"}``)
    extra: tuple[tuple[str, Any], ...] = field(default=())
    #: seconds to wait for a connect endpoint at start-up
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InvalidValueError("zenoh.mode", self.mode, " or ".join(MODES))
        for name in ("connect", "listen"):
            eps = getattr(self, name)
            if isinstance(eps, str) or not isinstance(eps, tuple):
                raise InvalidValueError(f"zenoh.{name}", eps, "a list of endpoints")
            for i, ep in enumerate(eps):
                if not isinstance(ep, str) or not ENDPOINT_RE.match(ep):
                    raise InvalidValueError(
                        f"zenoh.{name}.{i}", ep, "an endpoint such as tcp/127.0.0.1:7447"
                    )
        if self.mode == "client" and not self.connect:
            raise InvalidValueError(
                "zenoh.connect", list(self.connect), "at least one router endpoint in client mode"
            )
        if not isinstance(self.multicast_scouting, bool):
            raise InvalidValueError(
                "zenoh.multicast_scouting", self.multicast_scouting, "true or false"
            )
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise InvalidValueError("zenoh.config_file", self.config_file, "an existing file")
        if not (isinstance(self.timeout_s, int | float) and 0 < self.timeout_s < math.inf):
            raise InvalidValueError("zenoh.timeout_s", self.timeout_s, "a number of seconds > 0")
        for key, value in self.extra:
            try:
                json.dumps(value)
            except (TypeError, ValueError):
                raise InvalidValueError(f"zenoh.extra.{key}", value, "a JSON value") from None

    @classmethod
    def from_dict(cls, d: dict[str, Any], prefix: str = "zenoh") -> ZenohSettings:
        """From a ``[zenoh]`` config table (unknown keys are errors)."""
        known = {"mode", "connect", "listen", "multicast_scouting", "config_file", "extra",
                 "timeout_s"}  # fmt: skip
        for k in d:
            if k not in known:
                raise InvalidValueError(f"{prefix}.{k}", d[k], "one of " + ", ".join(sorted(known)))
        kw: dict[str, Any] = dict(d)
        for k in ("connect", "listen"):
            if k in kw:
                if not isinstance(kw[k], list):
                    raise InvalidValueError(f"{prefix}.{k}", kw[k], "a list of endpoints")
                kw[k] = tuple(kw[k])
        if "extra" in kw:
            if not isinstance(kw["extra"], dict):
                raise InvalidValueError(f"{prefix}.extra", kw["extra"], "a table")
            kw["extra"] = tuple(kw["extra"].items())
        return cls(**kw)

    def zenoh_config(self) -> Any:
        """The :class:`zenoh.Config` of these settings."""
        import zenoh

        try:
            cfg = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
            cfg.insert_json5("mode", json.dumps(self.mode))
            cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
            cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
            cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
            cfg.insert_json5("connect/timeout_ms", json.dumps(int(self.timeout_s * 1000)))
            for key, value in self.extra:
                cfg.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise InvalidValueError("zenoh", self.config_file or "settings", str(e)) from None
        return cfg


def open_session(settings: ZenohSettings) -> Any:
    """A Zenoh session (LinkError naming the endpoints if it cannot be opened)."""
    import zenoh

    cfg = settings.zenoh_config()
    try:
        return zenoh.open(cfg)
    except zenoh.ZError as e:
        where = ", ".join(settings.connect or settings.listen) or "no endpoint"
        raise LinkError(f"zenoh: cannot open a {settings.mode} session ({where}): {e}") from None


def free_tcp_port() -> int:
    """A TCP port of 127.0.0.1 that is free now (the OS picks it) — for a session that others
    must be told where to connect."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


__all__ = ["MODES", "ZenohSettings", "free_tcp_port", "open_session"]
