"""The UDP socket both ends of the rig link open: resolve an address, bind non-blocking."""

from __future__ import annotations

import socket

__all__ = ["bind", "resolve"]


def resolve(address: str, port: int) -> tuple[str, int]:
    """(IPv4 address, port) of a host name or address, as `recvfrom` reports a source, so
    that a datagram's source can be compared with it (OSError if it does not resolve)."""
    info = socket.getaddrinfo(address, port, socket.AF_INET, socket.SOCK_DGRAM)
    return str(info[0][4][0]), port


def bind(address: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to address:port (port 0: any free one); OSError if
    it cannot be bound, with nothing left open."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)
        sock.bind(resolve(address, port))
    except OSError:
        sock.close()
        raise
    return sock
