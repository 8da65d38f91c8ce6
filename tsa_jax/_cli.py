"""Command-line plumbing shared by the entry points (no JAX)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ._effects import DEFAULT_EFFECTS, EFFECTS
from .logs import sidecar_path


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


def output_file(path, keep=(), log: bool = False, kept: str = "one of this command's inputs") -> Path:
    """`path`, checked before any work is spent on what it will hold: not a
    folder, not one of `keep` (`kept` says what they are: by default the
    inputs, of which a log's sidecar, `run.json` beside `run.csv`, is the
    likeliest to be overwritten by mistake), and its folder made and writable.
    With `log`, the same for the sidecar `write_log` puts beside it, which
    must not be the file itself. ValueError (one line) where it cannot be
    written."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path}: is a folder, not a file to write")
    targets = {path: str(path)}
    if log:
        side = sidecar_path(path)
        if side == path:
            raise ValueError(f"{path}: a log is written as CSV with a .json sidecar beside it; name it .csv")
        targets[side] = f"{path}'s sidecar {side}"
    inputs = {Path(k).resolve() for k in keep if k is not None}
    for t, name in targets.items():
        if t.is_dir():
            raise ValueError(f"{name}: is a folder, not a file to write")
        if t.resolve() in inputs:
            raise ValueError(f"{name}: is {kept}; writing there would overwrite it")
    _make_folder(path.parent, path)
    for t, name in targets.items():
        if not os.access(t.parent, os.W_OK) or (t.exists() and not os.access(t, os.W_OK)):
            raise ValueError(f"cannot write {name}: permission denied")
    return path


def _make_folder(folder: Path, target: Path) -> None:
    blocking = next((a for a in (folder, *folder.parents) if a.exists()), None)
    if blocking is not None and not blocking.is_dir():
        raise ValueError(f"cannot write {target}: {blocking} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"cannot write {target}: {e.strerror} ({folder})") from None


def output_folder(path) -> Path:
    """`path` made as a folder to write figures into, before any work; ValueError
    (one line) where it is a file or cannot be made or written."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: exists and is not a folder (figures are written into a folder)")
    _make_folder(path, path)
    if not os.access(path, os.W_OK):
        raise ValueError(f"cannot write into {path}: permission denied")
    return path
