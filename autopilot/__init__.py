import sys as _sys


# sitl gets the hook and the unblock below by importing this package; gcs_tools, which imports neither package,
# keeps its own copy of the hook.
def _one_line_interrupt(kind, value, tb):
    """Run as a program (``python -m PKG.MOD``, ``mars-sitl``, ``mars-gcs``), a Ctrl-C that no handler caught --
    while the program is still starting (importing numpy/numba, before its own signal handling), or in a
    command without its own -- prints one line instead of a traceback; the exit status stays the
    interpreter's (killed by SIGINT: 130 in a shell)."""
    if issubclass(kind, KeyboardInterrupt):
        argv = getattr(_sys, "orig_argv", _sys.argv)
        prog = argv[argv.index("-m") + 1] if "-m" in argv[:-1] else _sys.argv[0].rsplit("/", 1)[-1]
        print(f"{prog}: interrupted", file=_sys.stderr, flush=True)
        return
    _sys.__excepthook__(kind, value, tb)


if _sys.argv[:1] == ["-m"] or _sys.argv[0].rsplit("/", 1)[-1] in ("mars-sitl", "mars-gcs"):
    _sys.excepthook = _one_line_interrupt
    import signal as _signal

    # a child of mars-sitl starts with SIGINT/SIGTERM blocked (the launcher records it first): take them now
    _signal.pthread_sigmask(_signal.SIG_UNBLOCK, {_signal.SIGINT, _signal.SIGTERM})

from . import kernel_cache as _kernel_cache  # noqa: E402

_kernel_cache.check()     # before any kernel loads from numba's cache (autopilot/kernel_cache.py)
