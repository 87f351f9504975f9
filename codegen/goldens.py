"""Golden files: the generated C of every bundled profile, in each numeric variant, checked in.

`python -m codegen.goldens [DIR]` (or `make goldens`) rewrites them after an intended change of a
template or a profile; tests/codegen/test_goldens.py compares the generator's output with them
and prints a unified diff on any difference.
"""
from __future__ import annotations

import sys
from pathlib import Path

from .generate import render, write
from .profile import PROFILE_DIR, load_profile
from .variants import numerics_for

DEFAULT_DIR = Path("tests") / "golden"


def cases() -> dict[str, dict[str, str]]:
    """{"<profile>/<numeric>": {file: text}} for each bundled profile and each numeric variant of its law."""
    out = {}
    for path in sorted(PROFILE_DIR.glob("*.toml")):
        prof = load_profile(path)
        for numeric in numerics_for(prof):
            out[f"{path.stem}/{numeric}"] = render(prof.with_changes(numeric=numeric))
    return out


def update(root: Path = DEFAULT_DIR) -> list[Path]:
    written = []
    for case, files in cases().items():
        d = Path(root) / case
        for stale in d.glob("*") if d.exists() else ():
            if stale.name not in files:
                stale.unlink()
        written += write(files, d)
    return written


if __name__ == "__main__":
    paths = update(Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_DIR)
    print(f"wrote {len(paths)} golden files", file=sys.stderr)
