"""The one module of the GCS endpoint that owns pymavlink: MAVLink 2 over a UDP socket on 127.0.0.1.

``MAVLINK20=1`` is set before pymavlink is imported (otherwise ``*_encode`` drops MAVLink 2 extension fields
such as ``mission_type``).  Encoding uses a per-endpoint ``mavlink.MAVLink(file, srcSystem, srcComponent)``
instance; nothing touches pymavlink's global dialect state.  The rest of ``autopilot.gcs`` imports the
dialect's constants and message objects from here (``mavlink``) and never imports pymavlink itself.

Addressing, as ArduPilot / PX4 SITL: the vehicle sends to its ``--out`` address (``udp:127.0.0.1:14550`` by
default, where ground stations listen with ``udpin``) from a socket bound to an ephemeral port on 127.0.0.1,
and also answers whoever talks to it (the sender address of every datagram received becomes a peer that
gets all traffic).  ``udpin:127.0.0.1:PORT`` instead binds PORT and only answers senders.  Only 127.0.0.1 /
localhost are accepted: this product never sends traffic elsewhere.  The peer table holds MAX_PEERS senders;
a new sender evicts the longest-silent one that is not *protected* (the endpoint protects the addresses of
ground stations that heartbeat or command the vehicle), and when every slot is protected the newcomer is not
answered (counted in ``stats.peers_refused``): fake source ports can never push a commanding ground station
out.

Parsing: every datagram is parsed on its own by a reset parser, so a garbage or truncated datagram can never
swallow the valid message of the next one; within one datagram, if a garbage prefix hides a message the
parser is restarted at each following start-of-frame byte.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

mavlink: Any = mavutil.mavlink          # the dialect module (MAVLink 2, 'all' = common + ardupilotmega)

LOCAL_HOSTS = ("127.0.0.1", "localhost")
MAX_PEERS = 8
PEER_EXPIRY_S = 60.0
_MAGIC = (0xFD, 0xFE)                   # MAVLink 2, MAVLink 1 start-of-frame


class AddressError(ValueError):
    """A connection string that is not udp/udpout/udpin on 127.0.0.1 with a port."""


class Address(NamedTuple):
    mode: str      # "out" (send to host:port, bind ephemeral) or "in" (bind host:port)
    host: str
    port: int


def parse_address(text: str) -> Address:
    """``udp:127.0.0.1:PORT`` / ``udpout:...`` (send there) or ``udpin:127.0.0.1:PORT`` (listen there)."""
    parts = str(text).split(":")
    if len(parts) != 3 or parts[0] not in ("udp", "udpout", "udpin"):
        raise AddressError(f"bad MAVLink address {text!r}: expected udp:127.0.0.1:PORT or udpin:127.0.0.1:PORT")
    kind, host, port_text = parts
    if host not in LOCAL_HOSTS:
        raise AddressError(f"bad MAVLink address {text!r}: only 127.0.0.1 is allowed")
    try:
        port = int(port_text)
    except ValueError:
        raise AddressError(f"bad MAVLink address {text!r}: port {port_text!r} is not a number") from None
    if not (0 < port < 65536 or (kind == "udpin" and port == 0)):
        raise AddressError(f"bad MAVLink address {text!r}: port out of range")
    return Address("in" if kind == "udpin" else "out", "127.0.0.1", port)


class LinkStats:
    def __init__(self) -> None:
        self.datagrams = 0
        self.messages = 0
        self.bad_datagrams = 0       # datagrams with no valid message at all
        self.unknown = 0             # messages with an id this dialect does not know
        self.send_errors = 0
        self.peers_refused = 0       # new senders not answered: every peer slot held by a protected peer


class UdpLink:
    """Non-blocking MAVLink UDP socket.  ``mav`` encodes (``link.send(link.mav.heartbeat_encode(...))``);
    :meth:`receive` yields ``(message, sender_address)`` for every valid message waiting."""

    def __init__(self, address: str, sysid: int, compid: int, wall_clock: Callable[[], float]):
        addr = parse_address(address)
        self.wall_clock = wall_clock
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            if addr.mode == "in":
                self.sock.bind((addr.host, addr.port))
                self.out: tuple[str, int] | None = None
            else:
                self.sock.bind(("127.0.0.1", 0))
                self.out = (addr.host, addr.port)
        except OSError as exc:
            self.sock.close()
            raise AddressError(f"cannot bind {address!r}: {exc.strerror or exc}") from None
        self.peers: dict[tuple[str, int], float] = {}
        self.protected: set[tuple[str, int]] = set()
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self._rx = mavlink.MAVLink(None)
        self._rx.robust_parsing = True
        self.stats = LinkStats()
        self._dests: list[tuple[str, int]] = [self.out] if self.out else []

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    # ---- sending -------------------------------------------------------------------------------------
    def write(self, buf: bytes) -> None:          # the 'file' of the encoding MAVLink instance
        for dest in self._dests:
            try:
                self.sock.sendto(buf, dest)
            except OSError:
                self.stats.send_errors += 1

    def send(self, msg: Any) -> None:
        self.mav.send(msg)

    # ---- receiving -----------------------------------------------------------------------------------
    def receive(self, max_datagrams: int = 64) -> Iterator[tuple[Any, tuple[str, int]]]:
        for _ in range(max_datagrams):
            try:
                data, sender = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:                 # e.g. ICMP port unreachable reported on a later call
                continue
            self.stats.datagrams += 1
            self._note_peer(sender)
            msgs = self._parse(data)
            if not msgs:
                self.stats.bad_datagrams += 1
            for m in msgs:
                self.stats.messages += 1
                yield m, sender

    def _note_peer(self, sender: tuple[str, int]) -> None:
        now = self.wall_clock()
        if sender not in self.peers:
            if len(self.peers) >= MAX_PEERS:
                free = [p for p in self.peers if p not in self.protected]
                if not free:
                    self.stats.peers_refused += 1
                    return
                del self.peers[min(free, key=self.peers.__getitem__)]
            self.peers[sender] = now
            self._refresh_dests(now)
        else:
            self.peers[sender] = now

    def protect(self, sender: tuple[str, int]) -> None:
        """Never evict ``sender`` for a newcomer (until it has been silent for PEER_EXPIRY_S)."""
        if sender in self.peers:
            self.protected.add(sender)

    def expire_peers(self) -> None:
        now = self.wall_clock()
        stale = [p for p, t in self.peers.items() if now - t > PEER_EXPIRY_S]
        for p in stale:
            del self.peers[p]
            self.protected.discard(p)
        if stale:
            self._refresh_dests(now)

    def _refresh_dests(self, now: float) -> None:
        dests = [self.out] if self.out else []
        dests += [p for p in self.peers if p != self.out]
        self._dests = dests

    def _reset_parser(self) -> None:
        p = self._rx
        p.buf = bytearray()
        p.buf_index = 0
        p.expected_length = mavlink.HEADER_LEN_V1 + 2
        p.have_prefix_error = False

    def _parse(self, data: bytes) -> list[Any]:
        start = 0
        good: list[Any] = []
        while start < len(data):
            self._reset_parser()
            try:
                msgs = self._rx.parse_buffer(data[start:]) or []
            except Exception:                 # pymavlink raises a variety of errors on hostile bytes
                msgs = []
            found = False
            for m in msgs:
                if isinstance(m, mavlink.MAVLink_bad_data):
                    continue
                if isinstance(m, mavlink.MAVLink_unknown):
                    self.stats.unknown += 1
                    found = True
                    continue
                good.append(m)
                found = True
            if found:
                break
            # nothing valid from here: restart at the next start-of-frame byte
            nxt = [i for i in (data.find(bytes([b]), start + 1) for b in _MAGIC) if i > 0]
            if not nxt:
                break
            start = min(nxt)
        self._reset_parser()
        return good

    def close(self) -> None:
        self.sock.close()
