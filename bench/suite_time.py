"""Where the test suite's time goes: wall and CPU per test file (issue 18: `.ci/run` in
≤ 6 min). Runs the suite (or the given pytest arguments) with bench/suite_time_plugin.py,
then prints a table; or, with ``--from FILE``, only summarises an earlier run's JSON lines.

    .venv/bin/python bench/suite_time.py [--out t.jsonl] [--top 30] [-- PYTEST ARGS]
    .venv/bin/python bench/suite_time.py --from t.jsonl
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def summarise(path: Path, top: int) -> str:
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    by = collections.defaultdict(lambda: [0.0, 0.0, 0])
    for r in rows:
        f = r["id"].split("::")[0]
        by[f][0] += r["wall_s"]
        by[f][1] += r["cpu_self_s"] + r["cpu_children_s"]
        by[f][2] += 1
    wall = sum(v[0] for v in by.values())
    cpu = sum(v[1] for v in by.values())
    out = [f"{len(rows)} tests: wall {wall:.0f} s, CPU {cpu:.0f} s (CPU / wall {cpu / wall:.2f} cores)", "",
           "| file | tests | wall s | CPU s | CPU / wall |", "|---|---|---|---|---|"]
    for f, (w, c, n) in sorted(by.items(), key=lambda kv: -kv[1][0])[:top]:
        out.append(f"| `{f}` | {n} | {w:.1f} | {c:.1f} | {c / w if w else 0:.2f} |")
    for part in ("tests/unit", "tests/integration", "tests/golden"):
        w = sum(v[0] for k, v in by.items() if k.startswith(part))
        c = sum(v[1] for k, v in by.items() if k.startswith(part))
        out.append(f"| all of `{part}` | {sum(v[2] for k, v in by.items() if k.startswith(part))} | {w:.1f} | "
                   f"{c:.1f} | {c / w if w else 0:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("suite_time.jsonl"))
    ap.add_argument("--from", dest="src", type=Path, help="summarise this earlier run only")
    ap.add_argument("--top", type=int, default=30)
    ap.add_argument("pytest_args", nargs="*")
    a = ap.parse_args(argv)
    if a.src is None:
        if a.out.exists():
            ap.error(f"{a.out} exists: give another --out (runs are appended, never mixed)")
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO / "bench"),
                                                                         os.environ.get("PYTHONPATH")])),
               "SUITE_TIME_OUT": str(a.out.resolve())}
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "suite_time_plugin", *a.pytest_args],
                       cwd=REPO, env=env)
    print(summarise(a.src or a.out, a.top))
    return 0


if __name__ == "__main__":
    sys.exit(main())
