"""Where a server the tool starts listens: 127.0.0.1 unless the user names another address.

Every server (`view --serve-web`, `view --spawn`, the live views of `record`) takes its address
from here, and one console line (`exposed_line`) says when the session is reachable from the
network and at which addresses: none of these servers authenticates its clients.
"""

from __future__ import annotations

DEFAULT_BIND = "127.0.0.1"
ANY_ADDRESS = ("0.0.0.0", "::", "")  # noqa: S104 - named, to recognise it


def check_bind(bind: str) -> str:
    """An address to listen on: an IPv4 or IPv6 address, or `localhost`; InvalidDataError otherwise."""
    import ipaddress

    from etouch_tools.errors import InvalidDataError

    if bind != "localhost":
        try:
            ipaddress.ip_address(bind)
        except ValueError:
            raise InvalidDataError(f"--bind {bind!r}: not an IP address (127.0.0.1, 0.0.0.0, ::, or one of this machine's)") from None
    return bind


def check_port_free(bind: str, port: int, *, what: str) -> None:
    """Refuse (one line) a port another program listens on: a server that cannot bind must not print
    the address as if it served there. Port 0 (any free port) always passes."""
    import socket

    from etouch_tools.errors import DeviceError

    if port == 0:
        return
    family = socket.AF_INET6 if ":" in bind else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((local_host(bind) if bind == "localhost" else bind, port))
        except OSError as exc:
            raise DeviceError(f"{what}: cannot listen on {bind}:{port} ({exc.strerror or exc}); choose another port") from None


def is_loopback(host: str) -> bool:
    return host in ("localhost", "::1") or host.startswith("127.")


def local_host(bind: str) -> str:
    """The address a client on this machine uses to reach a server bound to `bind`."""
    return "127.0.0.1" if bind in ANY_ADDRESS or is_loopback(bind) else bind


def reachable_addresses(bind: str) -> list[str]:
    """The addresses others reach a server bound to `bind` at: every interface's for 0.0.0.0 / ::."""
    if bind not in ANY_ADDRESS:
        return [bind]
    import socket

    import psutil

    families = (socket.AF_INET, socket.AF_INET6) if bind == "::" else (socket.AF_INET,)
    found = [a.address.split("%")[0] for addrs in psutil.net_if_addrs().values() for a in addrs
             if a.family in families and not is_loopback(a.address)]
    return sorted(set(found)) or [socket.gethostname()]


def url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def exposed_line(bind: str, what: str, *, urls: list[str] | None = None) -> str | None:
    """The one line saying that `what` (e.g. "the web viewer") is reachable from the network; None
    when bound to loopback. `urls`: where others open it (default: the addresses)."""
    if is_loopback(bind):
        return None
    where = ", ".join(urls or reachable_addresses(bind))
    return (f"{what}: bound to {bind}: the session is reachable from the network, at {where} "
            "(no authentication: anyone who can reach this machine can read it)")
