"""Where a stand-in (the fake UR controller, the Franka shim) may listen: loopback only.

A stand-in drives a simulated arm for anything that can reach it. :func:`check_listen_host`
refuses any address outside 127.0.0.0/8 and ``::1`` unless the user says ``--allow-remote``;
names are resolved, so ``localhost`` passes where it resolves to loopback.
"""

from __future__ import annotations

import ipaddress
import socket

__all__ = ["NonLoopbackHost", "check_listen_host", "is_loopback_address", "loopback_refusal", "resolve_listen_host"]


class NonLoopbackHost(ValueError):
    """A stand-in was asked to listen on an address that is not loopback (or cannot be resolved)."""


def is_loopback_address(address: str) -> bool:
    """True for an IP address in 127.0.0.0/8 or ``::1`` (also IPv4-mapped, ``::ffff:127.x.y.z``).

    Raises
    ------
    ValueError
        If ``address`` is not an IP address.
    """
    ip = ipaddress.ip_address(address.split("%", 1)[0])  # an IPv6 zone (fe80::1%lo) is not part of it
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback


def resolve_listen_host(host: str) -> tuple[str, ...]:
    """The IP addresses a ``--host`` value stands for: the address itself, or what a name resolves to.

    Raises
    ------
    NonLoopbackHost
        If the value is empty (every interface) or the name does not resolve.
    """
    literal = _ip_literal(host)
    if literal is not None:
        return (literal,)
    h = host.strip()
    if not h:
        raise NonLoopbackHost("--host '' means every interface, not a loopback address")
    try:
        infos = socket.getaddrinfo(h, None, proto=socket.IPPROTO_TCP)
    except (OSError, UnicodeError) as exc:
        raise NonLoopbackHost(f"--host {host}: cannot resolve it ({exc})") from None
    return tuple(sorted({str(info[4][0]) for info in infos}))


def loopback_refusal(host: str) -> str | None:
    """None if every address ``host`` stands for is loopback, else a one-line reason naming them.

    Raises
    ------
    NonLoopbackHost
        If ``host`` is empty or does not resolve.
    """
    addresses = resolve_listen_host(host)
    remote = [a for a in addresses if not is_loopback_address(a)]
    if addresses and not remote:
        return None
    if _ip_literal(host) is not None:
        return f"--host {host} is not a loopback address (127.0.0.0/8 or ::1)"
    return f"--host {host} resolves to {', '.join(remote) or 'nothing'}, not a loopback address (127.0.0.0/8 or ::1)"


def _ip_literal(host: str) -> str | None:
    """``host`` as a normalised IP address (``[::1]`` and zones allowed), or None if it is a name."""
    h = host.strip()
    if h.startswith("[") and h.endswith("]"):
        h = h[1:-1]
    try:
        return str(ipaddress.ip_address(h.split("%", 1)[0]))
    except ValueError:
        return None


def check_listen_host(host: str, *, allow_remote: bool = False) -> str | None:
    """Check a stand-in's listen address: loopback only, unless ``allow_remote``.

    Parameters
    ----------
    host : str
        The ``--host`` value: an IPv4/IPv6 address or a name (resolved; ``localhost`` passes
        when it resolves to loopback).
    allow_remote : bool
        The user said ``--allow-remote``: a non-loopback address is served, with a warning.

    Returns
    -------
    str or None
        A one-line warning to print (a non-loopback address allowed by ``allow_remote``), or
        None for a loopback address.

    Raises
    ------
    NonLoopbackHost
        A one-line reason, naming the address, for a non-loopback address without
        ``allow_remote`` (and for an empty or unresolvable one, always).
    """
    refusal = loopback_refusal(host)
    if refusal is None:
        return None
    if not allow_remote:
        raise NonLoopbackHost(f"{refusal}; the stand-ins serve loopback only: use 127.0.0.1 (or another "
                              "127.x.y.z), or pass --allow-remote if you mean to serve the network")
    return (f"{refusal}: serving it because of --allow-remote; anything that can reach it can drive this "
            "stand-in")
