"""Command-line plumbing shared by the entry points (no JAX)."""

from __future__ import annotations

import argparse
import sys

from ._effects import DEFAULT_EFFECTS, EFFECTS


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


def kv_arg(text: str) -> tuple[str, float]:
    """argparse type of `NAME=VALUE` (a float)."""
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    try:
        return key.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{key}: not a number: {value!r}") from None


def effect_arg(text: str) -> tuple[str, dict]:
    """argparse type of `NAME[:k=v,...]`, a catalogue effect in its public
    parameters; values not given take the moderate sizes of `DEFAULT_EFFECTS`."""
    name, _, rest = text.partition(":")
    if name not in EFFECTS:
        raise argparse.ArgumentTypeError(f"unknown effect {name!r}; known: {', '.join(EFFECTS)}")
    values = dict(DEFAULT_EFFECTS[name])
    if rest:
        for item in rest.split(","):
            k, v = kv_arg(item)
            if k not in values:
                raise argparse.ArgumentTypeError(f"effect {name} takes {', '.join(values)}, not {k!r}")
            values[k] = v
    return name, values
