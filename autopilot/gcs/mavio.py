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

Parsing: every datagram is framed on its own (``_frames``: start-of-frame byte, length, CRC), so a garbage or
truncated datagram can never swallow the valid message of the next one, a garbage prefix cannot hide a
message behind it, and hostile bytes cost a scan, not a parse; only CRC-valid frames reach pymavlink's
decoder.  A datagram longer than MAX_DATAGRAM (4 kB: fourteen full-size frames) is counted
(``stats.oversized``) and dropped unparsed.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable, Iterator
from typing import Any, NamedTuple

os.environ["MAVLINK20"] = "1"
import fastcrc  # noqa: E402  (pymavlink's accelerated CRC dependency)
from pymavlink import mavutil  # noqa: E402

_crc16 = fastcrc.crc16.mcrf4xx

mavlink: Any = mavutil.mavlink          # the dialect module (MAVLink 2, 'all' = common + ardupilotmega)

LOCAL_HOSTS = ("127.0.0.1", "localhost")
MAX_PEERS = 8
MAX_DATAGRAM = 4096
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
        self.oversized = 0           # datagrams over MAX_DATAGRAM, dropped unparsed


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
                data, sender = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:                 # e.g. ICMP port unreachable reported on a later call
                continue
            self.stats.datagrams += 1
            if len(data) > MAX_DATAGRAM:
                self.stats.oversized += 1
                continue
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

    def _frames(self, data: bytes) -> list[bytes]:
        """The CRC-valid frames in a datagram, found by framing alone (magic, length, CRC with the message's
        CRC_EXTRA): garbage costs a ``find`` per start-of-frame byte, never a parse.  (pymavlink's own parser
        makes a bad-data object per garbage byte, and restarting it at every magic byte of a hostile 4 kB
        datagram cost tens of ms of the control period: a fuzz stream of 300 datagrams/s stalled the flight.)
        Frames of ids this dialect does not know are counted in ``stats.unknown`` and skipped."""
        out: list[bytes] = []
        i, n = 0, len(data)
        known = mavlink.mavlink_map
        while i < n:
            a, b = data.find(b"\xfd", i), data.find(b"\xfe", i)
            j = a if b < 0 else b if a < 0 else min(a, b)
            if j < 0:
                break
            if data[j] == 0xFD:
                if n - j < 12:
                    break
                plen, hdr = data[j + 1], 10
                total = 12 + plen + (13 if data[j + 2] & 1 else 0)
                msgid = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
            else:
                if n - j < 8:
                    break
                plen, hdr = data[j + 1], 6
                total = 8 + plen
                msgid = data[j + 5]
            if n - j < total:
                i = j + 1
                continue
            cls = known.get(msgid)
            pend = j + hdr + plen
            if cls is None:
                self.stats.unknown += 1
                i = j + 1
                continue
            if _crc16(bytes((cls.crc_extra,)), _crc16(data[j + 1:pend])) != data[pend] | (data[pend + 1] << 8):
                i = j + 1
                continue
            out.append(data[j:j + total])
            i = j + total
        return out

    def _parse(self, data: bytes) -> list[Any]:
        good: list[Any] = []
        for frame in self._frames(data):
            try:
                m = self._rx.decode(bytearray(frame))
            except Exception:                 # a valid CRC over an undecodable payload: counted as bad
                continue
            if isinstance(m, mavlink.MAVLink_unknown):
                self.stats.unknown += 1
                continue
            good.append(m)
        return good

    def close(self) -> None:
        self.sock.close()
