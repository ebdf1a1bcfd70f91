"""A seeded loopback UDP proxy that drops, duplicates, delays and (by the delays) reorders datagrams between a
vehicle that sends to ``vehicle_port`` (its ``--out``) and a ground station listening on ``gcs_port``
(``udpin``).  Both directions get the same impairment, each datagram its own draws from one
``random.Random(seed)``: the same seed gives the same decisions for the same traffic.  Wall clock only (this
is a network stand-in, not simulation code); 127.0.0.1 only; the thread stops with :meth:`close`.
"""

from __future__ import annotations

import heapq
import random
import select
import socket
import threading
import time


class LossyProxy:
    def __init__(self, gcs_port: int, loss: float = 0.2, dup: float = 0.05, delay_s: float = 0.05,
                 seed: int = 0):
        self.loss, self.dup, self.delay_s = loss, dup, delay_s
        self.rng = random.Random(seed)
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.gcs_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_side.bind(("127.0.0.1", 0))
        self.gcs_addr = ("127.0.0.1", gcs_port)
        self.vehicle_addr: tuple[str, int] | None = None
        self.counts = {"in": 0, "dropped": 0, "duplicated": 0, "out": 0}
        self._queue: list[tuple[float, int, socket.socket, bytes, tuple]] = []
        self._n = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def vehicle_port(self) -> int:
        """Where the vehicle sends (its ``--out udp:127.0.0.1:PORT``)."""
        return self.vehicle_side.getsockname()[1]

    def _schedule(self, sock: socket.socket, data: bytes, dest: tuple) -> None:
        self.counts["in"] += 1
        if self.rng.random() < self.loss:
            self.counts["dropped"] += 1
            return
        copies = 2 if self.rng.random() < self.dup else 1
        self.counts["duplicated"] += copies - 1
        for _ in range(copies):
            self._n += 1
            heapq.heappush(self._queue, (time.monotonic() + self.rng.uniform(0.0, self.delay_s), self._n,
                                         sock, data, dest))

    def _run(self) -> None:
        socks = [self.vehicle_side, self.gcs_side]
        while not self._stop.is_set():
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, sock, data, dest = heapq.heappop(self._queue)
                try:
                    sock.sendto(data, dest)
                    self.counts["out"] += 1
                except OSError:
                    pass
            wait = min(0.01, max(0.0, self._queue[0][0] - now)) if self._queue else 0.01
            try:
                ready, _, _ = select.select(socks, [], [], wait)
            except (OSError, ValueError):
                return
            for s in ready:
                try:
                    data, src = s.recvfrom(65535)
                except OSError:
                    continue
                if s is self.vehicle_side:
                    self.vehicle_addr = src
                    self._schedule(self.gcs_side, data, self.gcs_addr)
                elif self.vehicle_addr is not None:
                    self._schedule(self.vehicle_side, data, self.vehicle_addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.vehicle_side.close()
        self.gcs_side.close()

    def __enter__(self) -> LossyProxy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
