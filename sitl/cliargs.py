"""argparse with one-line errors: ``error: <what and why>`` on stderr, exit status 2 (no usage dump),
and the argument types the sitl command lines share."""

from __future__ import annotations

import argparse
import sys

SEED_MAX = 2**63 - 1


class ArgumentParser(argparse.ArgumentParser):
    def error(self, message: str):  # noqa: D401 - argparse hook
        print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def seed(text: str) -> int:
    """``--seed``: an integer in [0, 2^63 - 1] (what numpy's SeedSequence takes)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{value} is outside [0, 2^63 - 1]")
    return value
