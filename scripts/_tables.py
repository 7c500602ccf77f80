"""The closing lines every table script prints: what was run, how long it took, the command that
reproduces it; the Markdown goes to stdout and, with --out, to a file."""

from __future__ import annotations

import sys
from pathlib import Path


def finish(lines: list[str], what: str, seconds: float, script: str, argv, out: str | None) -> int:
    args = " ".join(argv if argv is not None else sys.argv[1:])
    lines = lines + ["", f"_{what}, {seconds:.0f} s (`python3 scripts/{script} {args}`)._"]
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        Path(out).write_text(text)
    return 0
