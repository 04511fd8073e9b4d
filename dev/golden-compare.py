#!/usr/bin/env python3
"""Compare two trees written by dev/golden.sh: every file byte for byte, except what holds
wall times or the machine's load (JSON keys naming a time, the lines of report.md, summary.md
and logs that state times). Prints each difference and exits 1 if there is any."""
import json
import re
import sys
from pathlib import Path

# JSON keys whose values are measured times, not results.
TIME_KEY = re.compile(r"(wall|time|elapsed|_s$|seconds)", re.I)
# Text lines that state a time ("… in 16 s", "wall 2.7 s", "12.3 min").
TIME_LINE = re.compile(r"(\bwall\b|\d\s*(s|ms|min)\b|\bseconds?\b|elapsed)", re.I)
SKIP = {"run.lock", "reproduce.log"}  # the log interleaves concurrent chains


def strip_times(v):
    if isinstance(v, dict):
        return {k: (None if TIME_KEY.search(k) else strip_times(x)) for k, x in v.items()}
    if isinstance(v, list):
        return [strip_times(x) for x in v]
    return v


def normalized(path: Path) -> bytes:
    data = path.read_bytes()
    if path.suffix == ".json":
        try:
            return json.dumps(strip_times(json.loads(data)), sort_keys=True).encode()
        except ValueError:
            return data
    if path.suffix in (".md", ".log", ".txt"):
        kept, in_times = [], False
        for line in data.decode(errors="replace").splitlines():
            # report.md's section of wall times per stage: a table of bare numbers.
            if line.startswith("## "):
                in_times = "wall time" in line.lower()
            if not in_times and not TIME_LINE.search(line):
                kept.append(line)
        return "\n".join(kept).encode()
    return data


def files(root: Path):
    return {p.relative_to(root): p for p in root.rglob("*") if p.is_file() and p.name not in SKIP}


def main(a: str, b: str) -> int:
    fa, fb = files(Path(a)), files(Path(b))
    bad = 0
    for rel in sorted(set(fa) | set(fb)):
        if rel not in fa or rel not in fb:
            print(f"only in {'after' if rel not in fa else 'before'}: {rel}")
            bad += 1
        elif normalized(fa[rel]) != normalized(fb[rel]):
            print(f"differs: {rel}")
            bad += 1
    print(f"{len(set(fa) | set(fb))} files, {bad} differences")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:3]))
