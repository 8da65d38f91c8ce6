"""Command-line plumbing shared by the entry points (no JAX)."""

from __future__ import annotations

import argparse
import sys


class Parser(argparse.ArgumentParser):
    """An argparse parser whose usage errors are one line on stderr, exit 2."""

    def error(self, message):
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def run(main, argv=None) -> int:
    """`main(argv)`, with a usage error's SystemExit turned into its code."""
    try:
        return main(argv)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 2
