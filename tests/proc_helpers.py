"""Processes and instances for the tests that start real processes (``mars-sitl``, ``sitl.hil``, ``autopilot``),
safe when two test runs share the machine.

- **Instances** come from ``sitl.launch.free_instance``: a lease (an flock'ed file per instance under the temp
  dir, held by this pytest process until released or until it dies) plus a check that the simulator's TCP port
  is free; ``lease_instance`` also checks the UDP ports a test listens on (``gcs_port(N)`` and the next two).
  Two concurrent runs therefore never get the same instance, port or sysid.
- **Stopping** is by the pids the test started: each launcher runs in a session of its own
  (``start_new_session=True``), so it and the children it spawns share one process group, the group the test
  created; what is left of it is found by process group (``/proc/PID/stat``), never by matching command lines.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from pathlib import Path

from sitl.launch import free_instance, release_instance

GCS_BASE_PORT, GCS_STRIDE = 14550, 10     # mars-sitl's own --out default for instance N: 14550 + 10 N
FIRST, LAST = 100, 250                    # test instances: sysid 1 + N stays below the GCS's 255


def gcs_port(instance: int) -> int:
    return GCS_BASE_PORT + GCS_STRIDE * instance


def udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def lease_instance(udp_ports: int = 3) -> int:
    """An instance leased to this process (``release_instance`` it when done) whose simulator TCP port and
    ``udp_ports`` UDP ports from ``gcs_port(N)`` on are free now."""
    busy = []
    try:
        for _ in range(LAST - FIRST + 1):
            n = free_instance(FIRST, LAST)
            if all(udp_free(gcs_port(n) + k) for k in range(udp_ports)):
                return n
            busy.append(n)                 # keep it leased while looking further, so it is not drawn again
        raise RuntimeError(f"no instance in {FIRST}-{LAST} with free ports")
    finally:
        for n in busy:
            release_instance(n)


def group_pids(pgid: int) -> list[int]:
    """Live (not zombie) processes of process group ``pgid``, from /proc."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if len(fields) > 2 and fields[0] != "Z" and int(fields[2]) == pgid:
            out.append(int(d.name))
    return out


def reap_group(pgid: int, grace_s: float = 2.0) -> list[int]:
    """Wait up to ``grace_s`` for process group ``pgid`` to empty, then SIGKILL what is left of it (its
    members, re-read just before).  -> the pids that were still there after the grace (orphans)."""
    deadline = time.monotonic() + grace_s
    left = group_pids(pgid)
    while left and time.monotonic() < deadline:
        time.sleep(0.1)
        left = group_pids(pgid)
    if left:
        try:
            os.killpg(pgid, signal.SIGKILL)
        except OSError:
            pass
        end = time.monotonic() + 5.0
        while group_pids(pgid) and time.monotonic() < end:
            time.sleep(0.05)
    return left


def stop_process(p: subprocess.Popen, steps=((signal.SIGINT, 20.0), (signal.SIGTERM, 5.0),
                                              (signal.SIGKILL, 5.0))) -> None:
    """Signal ``p`` (by its pid) with each (signal, wait s) in turn until it has exited (bounded)."""
    for sig, wait in steps:
        if p.poll() is not None:
            return
        try:
            p.send_signal(sig)
        except OSError:
            pass
        try:
            p.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            continue


def run_in_group(args: list[str], timeout: float, **kw) -> tuple[subprocess.CompletedProcess, list[int]]:
    """``subprocess.run(args, capture_output=True, text=True, timeout=...)`` in a session (process group) of
    its own; on the way out the child is killed by its pid if still running and what is left of its group
    is reaped.  -> (the completed process, the pids of the group still alive after it exited)."""
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, **kw)
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate(timeout=10)
        left = reap_group(proc.pid)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err), left


def run_many(cmds: list[list[str]], timeout: float, workers: int | None = None,
             **kw) -> list[subprocess.CompletedProcess]:
    """``subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)`` for every command,
    ``workers`` at a time (default: one per core), results in the order of ``cmds``.  For independent
    command-line checks: the test process alone would leave the other core idle while each one runs."""
    from concurrent.futures import ThreadPoolExecutor

    def one(cmd):
        return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)

    with ThreadPoolExecutor(workers or max(1, os.cpu_count() or 1)) as pool:
        return list(pool.map(one, cmds))
