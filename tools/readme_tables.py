"""Copy the benchmark tables from benchmarks/results/*.md into the README and docs/*.md.

Those files hold ``<!-- results:NAME -->`` ... ``<!-- /results:NAME -->`` blocks; each is
replaced by the table (and the command/machine line) of ``benchmarks/results/NAME.md``
(NAME may name a sub-folder's file, e.g. ``sphere_no_augmentation/sphere``),
so no page carries a number that no run produced.

    python tools/readme_tables.py                  # every block
    python tools/readme_tables.py sphere bench_guide   # only these blocks
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def block(name: str) -> str:
    lines = (ROOT / "benchmarks" / "results" / f"{name}.md").read_text().strip().splitlines()
    return "\n".join(lines[1:]).strip()  # drop the "# name" title


def main(argv: list[str] | None = None) -> int:
    only = set(sys.argv[1:] if argv is None else argv)
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = page.read_text()
        names = [n for n in re.findall(r"<!-- results:([\w/]+) -->", text) if not only or n in only]
        for name in names:
            pattern = re.compile(rf"(<!-- results:{name} -->\n).*?(<!-- /results:{name} -->)", re.S)
            text = pattern.sub(lambda m: m.group(1) + block(name) + "\n" + m.group(2), text)
        page.write_text(text)
        if names:
            print(f"{page.relative_to(ROOT)}: {', '.join(names)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
