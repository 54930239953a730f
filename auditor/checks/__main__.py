"""``python -m auditor.checks [--check] [PATH]``: write docs/rules.md from the checks' docstrings.

With ``--check`` nothing is written; the exit status is 1 when the file differs from the
docstrings (for CI). ``-`` as PATH prints to stdout.
"""

from __future__ import annotations

import sys
from pathlib import Path

from . import rules_markdown

DEFAULT = Path(__file__).resolve().parents[2] / "docs" / "rules.md"


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    check = "--check" in args
    args = [a for a in args if a != "--check"]
    text = rules_markdown()
    if args and args[0] == "-":
        sys.stdout.write(text)
        return 0
    path = Path(args[0]) if args else DEFAULT
    if check:
        same = path.exists() and path.read_text(encoding="utf-8") == text
        if not same:
            sys.stderr.write(f"{path} is out of date: run `python -m auditor.checks`\n")
        return 0 if same else 1
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    sys.stdout.write(f"wrote {path} ({text.count(chr(10))} lines)\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
