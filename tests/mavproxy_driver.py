"""MAVProxy as the tests drive it: ``mavproxy.py --master=udpin:127.0.0.1:PORT`` fed commands on standard
input (``--cmd`` runs before the link has a peer; ``reference/mavlink-clients.md``), its output collected by a
reader thread.  End of input makes MAVProxy exit; the context manager closes it, waits (bounded) and kills it
by its pid if it lingers."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path


def mavproxy_exe() -> str | None:
    exe = Path(sys.executable).with_name("mavproxy.py")
    return str(exe) if exe.exists() else shutil.which("mavproxy.py")


class MavProxy:
    def __init__(self, master_port: int, cwd: Path, out_port: int | None = None, exe: str | None = None):
        exe = exe or mavproxy_exe()
        if exe is None:
            raise FileNotFoundError("mavproxy.py not installed")
        args = [sys.executable, exe, f"--master=udpin:127.0.0.1:{master_port}"]
        if out_port is not None:
            args.append(f"--out=udp:127.0.0.1:{out_port}")
        self.proc = subprocess.Popen(args + ["--cmd=set param_ftp 0", "--no-state"], cwd=cwd,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True)
        self.output: list[str] = []
        self._reader = threading.Thread(target=lambda: self.output.extend(iter(self.proc.stdout.readline, "")),
                                        daemon=True)
        self._reader.start()

    def say(self, cmd: str) -> None:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def printed(self, text: str) -> bool:
        return any(text in line for line in list(self.output))

    def count(self, text: str) -> int:
        return sum(text in line for line in list(self.output))

    def tail(self, n: int = 20) -> str:
        return "".join(self.output[-n:])

    def wait_printed(self, text: str, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.printed(text):
                return True
            time.sleep(0.05)
        return self.printed(text)

    def close(self) -> None:
        try:
            self.proc.communicate(timeout=10)     # end of input makes MAVProxy exit
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.communicate()
        self._reader.join(5.0)

    def __enter__(self) -> MavProxy:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
