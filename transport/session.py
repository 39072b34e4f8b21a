"""Opening Zenoh sessions that stay on loopback unless told otherwise.

Zenoh's own defaults (checked with ``zenoh`` 1.10.2) listen on every interface (peer:
``tcp/[::]:0``, router: ``tcp/[::]:7447``) and scout for peers by UDP multicast on
``224.0.0.224:7446``. :class:`SessionConfig` instead turns multicast and gossip scouting off
and lists the endpoints explicitly; with scouting off, ``scouting.delay`` is set to 0 (zenoh
otherwise holds ``zenoh.open`` of a router for 500 ms). An empty ``listen.endpoints`` list
makes zenoh listen on nothing at all (no socket is opened), which is what ``listen=()``
gives: such a session can still connect out. A node that others must reach listens
explicitly, normally on :data:`DEFAULT_ENDPOINT`.

A listen endpoint off loopback (anything but 127.0.0.0/8, ``[::1]``, ``localhost`` or a unix
socket) is refused unless ``allow_non_loopback=True``; the CLI passes that only when the user
asks, and a warning is logged. Connect endpoints may be remote.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zenoh

from transport.errors import EndpointError

log = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the controller listens by default and the other nodes connect."""

_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe")


def _split_endpoint(field: str, endpoint: str) -> tuple[str, str, int | None]:
    """(protocol, host, port) of ``proto/host:port[?meta][#config]``; host unbracketed.

    Port is None for protocols without one (unix sockets and pipes).
    """
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise EndpointError(
            field, endpoint, "expected <protocol>/<address>, e.g. " + DEFAULT_ENDPOINT
        )
    protocol, address = endpoint.split("/", 1)
    address = address.split("#", 1)[0].split("?", 1)[0]
    if protocol in _LOCAL_PROTOCOLS:
        if not address:
            raise EndpointError(field, endpoint, "expected a socket path after the protocol")
        return protocol, address, None
    if protocol not in _IP_PROTOCOLS:
        raise EndpointError(
            field,
            endpoint,
            "unknown protocol, expected one of " + ", ".join(_IP_PROTOCOLS + _LOCAL_PROTOCOLS),
        )
    host, sep, port_text = address.rpartition(":")
    if not sep or not host or not port_text.isdigit() or int(port_text) > 65535:
        raise EndpointError(field, endpoint, "expected <host>:<port> with a port in 0..65535")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise EndpointError(field, endpoint, "an IPv6 address must be in brackets, e.g. [::1]")
    if not host:
        raise EndpointError(field, endpoint, "expected a host before the port")
    return protocol, host, int(port_text)


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether ``endpoint`` only reaches this machine (127.0.0.0/8, ::1, localhost, unix socket).

    Raises:
        EndpointError: ``endpoint`` is malformed.
    """
    protocol, host, _ = _split_endpoint("endpoint", endpoint)
    if protocol in _LOCAL_PROTOCOLS:
        return True
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def config_value(config: zenoh.Config, key: str) -> Any:
    """The value at ``key`` (``"listen/endpoints"``) of a zenoh Config, as Python data.

    ``zenoh.Config.get_json`` returns JSON text; an unset key reads as None.
    """
    return json.loads(config.get_json(key))


def _effective_listen(config: zenoh.Config, mode: str) -> list[str]:
    """The listen endpoints zenoh will use in ``mode`` (zenoh may give a per-mode dict)."""
    value = config_value(config, "listen/endpoints")
    if isinstance(value, dict):
        value = value.get(mode, [])
    return list(value or [])


@dataclass(frozen=True)
class SessionConfig:
    """How one node opens its Zenoh session.

    Attributes:
        listen: Endpoints to listen on (``"tcp/127.0.0.1:7447"``); empty: listen on nothing
            (or, with ``config_file``, keep the file's). Port 0 picks a free port.
        connect: Endpoints to connect to; empty: none (or the file's).
        config_file: A zenoh JSON5/JSON/YAML config to start from; ``listen``, ``connect``
            and ``mode`` are applied on top only when given. Its scouting settings are kept
            (a warning is logged when multicast scouting stays on).
        mode: ``"peer"``, ``"client"`` (needs ``connect``, cannot listen) or ``"router"``;
            None: the file's mode, or ``"peer"`` without a file.
        allow_non_loopback: Allow listen endpoints off loopback, including a config file that
            leaves zenoh's listen-everywhere default in place.
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None
    mode: Mode | None = None
    allow_non_loopback: bool = False

    def effective_mode(self, config: zenoh.Config | None = None) -> Mode:
        """The mode the session will run in."""
        if self.mode is not None:
            return self.mode
        if config is not None:
            mode = config_value(config, "mode")
            if mode in MODES:
                return mode
        return "peer"

    def _check(self) -> None:
        if self.mode is not None and self.mode not in MODES:
            raise EndpointError("mode", self.mode, "expected one of " + ", ".join(MODES))
        for field, endpoints in (("listen", self.listen), ("connect", self.connect)):
            if isinstance(endpoints, str):
                raise EndpointError(field, endpoints, "expected a tuple of endpoints, not a string")
            for endpoint in endpoints:
                _, _, port = _split_endpoint(field, endpoint)
                if field == "connect" and port == 0:
                    raise EndpointError(field, endpoint, "a connect port must be in 1..65535")

    def _check_listen(self, endpoints: list[str], source: str) -> None:
        for endpoint in endpoints:
            if is_loopback_endpoint(endpoint):
                continue
            if not self.allow_non_loopback:
                raise EndpointError(
                    "listen",
                    endpoint,
                    f"{source} listens off loopback; allowed only with allow_non_loopback=True "
                    "(loopback is 127.0.0.0/8, [::1], localhost or a unix socket)",
                )
            log.warning("zenoh session listens on %s, reachable from other machines", endpoint)

    def to_zenoh_config(self) -> zenoh.Config:
        """The zenoh Config for this node.

        Raises:
            EndpointError: A malformed endpoint, a non-loopback listen endpoint without
                ``allow_non_loopback``, a client without ``connect`` or with ``listen``, or a
                config file that cannot be loaded (``field="config_file"``).
        """
        self._check()
        if self.config_file is None:
            config = zenoh.Config.from_json5(
                json.dumps(
                    {
                        "scouting": {
                            "multicast": {"enabled": False},
                            "gossip": {"enabled": False},
                            "delay": 0,
                        },
                        "listen": {"endpoints": []},
                        "connect": {"endpoints": []},
                    }
                )
            )
        else:
            try:
                config = zenoh.Config.from_file(str(self.config_file))
            except zenoh.ZError as e:
                raise EndpointError("config_file", str(self.config_file), str(e)) from None
        mode = self.effective_mode(config)
        _insert(config, "mode", "mode", mode)
        if self.listen or self.config_file is None:
            _insert(config, "listen", "listen/endpoints", list(self.listen))
        if self.connect or self.config_file is None:
            _insert(config, "connect", "connect/endpoints", list(self.connect))
        if mode == "client":
            if self.listen:
                raise EndpointError("listen", self.listen, "a client cannot listen; use peer mode")
            connect = config_value(config, "connect/endpoints")
            if not connect:
                raise EndpointError("connect", self.connect, "a client needs a connect endpoint")
        else:
            source = "the zenoh config" if self.config_file is None else str(self.config_file)
            self._check_listen(_effective_listen(config, mode), source)
        scouting = config_value(config, "scouting/multicast/enabled")
        if self.config_file is not None and scouting is not False:
            log.warning("%s leaves zenoh multicast scouting on", self.config_file)
        return config


def _insert(config: zenoh.Config, field: str, key: str, value: Any) -> None:
    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as e:
        raise EndpointError(field, value, f"zenoh refused it: {e}") from None


def open_session(cfg: SessionConfig) -> zenoh.Session:
    """Open a zenoh session for ``cfg`` (see :meth:`SessionConfig.to_zenoh_config`).

    Raises:
        EndpointError: As ``to_zenoh_config``.
        zenoh.ZError: Zenoh could not open the session (port taken, router unreachable in
            client mode, authentication refused, ...).
    """
    return zenoh.open(cfg.to_zenoh_config())
