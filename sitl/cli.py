"""``mars-sitl``: the two-process SITL launcher, and one entry point for the simulator's tools.

    mars-sitl [flags]         start the sitl and autopilot processes (mars-sitl --help lists the flags)
    mars-sitl analysis ...    (= python -m sitl.analysis ...)
    mars-sitl scenarios ...   (= python -m sitl.scenarios ...)
    mars-sitl demo ...        (= python -m sitl.demo ...)
    mars-sitl campaign ...    (= python -m sitl.campaign ...)
"""

from __future__ import annotations

import sys

COMMANDS = ("analysis", "scenarios", "demo", "campaign")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0].startswith("-"):
        if argv and argv[0] in ("-h", "--help"):
            print(__doc__.strip() + "\n")
        from .launch import main as launch

        return launch(argv)
    cmd, rest = argv[0], argv[1:]
    if cmd == "analysis":
        from .analysis.__main__ import main as run
    elif cmd == "scenarios":
        from .scenarios.__main__ import main as run
    elif cmd == "demo":
        from .demo import main as run
    elif cmd == "campaign":
        from .campaign.__main__ import main as run
    else:
        print(f"error: unknown command {cmd!r}: choose one of {', '.join(COMMANDS)}, or flags to launch "
              "the SITL (see --help)", file=sys.stderr)
        return 2
    return run(rest)


if __name__ == "__main__":
    sys.exit(main())
