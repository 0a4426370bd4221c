"""The live view's address and pace, as the command line and the Python API give them.

``--live [HOST:]PORT``: HOST defaults to 127.0.0.1 (never another interface unless named; an
IPv6 address in brackets, ``[::1]:8765``); PORT 0 asks for any free port. ``--pace FACTOR``:
lockstep simulated time advances at FACTOR × wall time (> 0, finite).
"""

from __future__ import annotations

import math
import socket
from dataclasses import dataclass

from psmc_hil.errors import ConfigError

DEFAULT_HOST = "127.0.0.1"


class LiveOptionError(ConfigError):
    """A bad ``--live`` or ``--pace`` (exit 2, one line)."""


@dataclass(frozen=True)
class LiveAddress:
    """Where the live view listens. :param host: a host name or address. :param port: 0–65535."""

    host: str
    port: int

    @property
    def url(self) -> str:
        """``ws://HOST:PORT`` (IPv6 in brackets)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"


def parse_live(text: str) -> LiveAddress:
    """``[HOST:]PORT`` → :class:`LiveAddress`.

    :raises LiveOptionError: not of that form, or the port is not 0–65535.
    """
    host, sep, port_text = text.strip().rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise LiveOptionError(f"--live {text}: write an IPv6 address in brackets, [::1]:PORT")
    if sep and not host:
        raise LiveOptionError(f"--live {text}: the host before ':' is empty")
    if not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise LiveOptionError(f"--live {text}: expected [HOST:]PORT with PORT 0-65535")
    return LiveAddress(host, int(port_text))


def check_pace(pace: float) -> float:
    """The pace factor, if it is finite and > 0.

    :raises LiveOptionError: otherwise.
    """
    if not (math.isfinite(pace) and pace > 0):
        raise LiveOptionError(f"--pace {pace}: must be a finite number > 0")
    return float(pace)


def reserve(address: LiveAddress) -> LiveAddress:
    """Check that ``address`` can be listened on now; a port 0 becomes the free port found.

    The server itself binds later, where the log is written (another thread or process): a
    program that takes the port in between makes the live view fail (noted in the log's
    errors), never the run.

    :raises LiveOptionError: the host does not resolve, is not an address of this machine, or
        the port is in use.
    """
    try:
        infos = socket.getaddrinfo(
            address.host, address.port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )
    except (socket.gaierror, UnicodeError) as exc:
        raise LiveOptionError(f"--live {address.host}: cannot resolve the host: {exc}") from None
    family, kind, proto, _name, where = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(where)
            probe.listen(1)
        except OSError as exc:
            what = exc.strerror or str(exc)
            raise LiveOptionError(
                f"--live {address.host}:{address.port}: cannot listen there: {what}"
            ) from None
        port = probe.getsockname()[1]
    return LiveAddress(str(where[0]), int(port))


def require_sdk() -> None:
    """:raises LiveOptionError: foxglove-sdk (the ``live`` extra) is not installed."""
    try:
        import foxglove  # noqa: F401
    except ImportError as exc:
        raise LiveOptionError(
            f"--live needs foxglove-sdk ({exc}): pip install 'psmc-hil[live]'"
        ) from None
