"""How the experiment scripts leave their figures: a JSON file, and a line saying where."""

from __future__ import annotations

import json
from pathlib import Path


def write_json(path: Path, result: dict) -> None:
    """`result` as indented JSON at `path` (its folder made), and 'wrote PATH'."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")
