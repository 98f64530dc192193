"""Side by side: several bench/slopes/run.py outputs (their .json) on the same seeds and grid,
e.g. a control term off and on (issue 19, bench/results/terms.md).

    .venv/bin/python bench/slopes/compare.py LABEL=out.json[.gz] [LABEL=out.json ...] [--md OUT.md]

Per scenario and slope: successes out of the seeds, the seeds that fell (walk time, which way,
``s`` = standing before the walk), the median of the torso's largest roll and pitch while
walking and of its tilt RMS over the seeds that did not fall, and the median progress.
"""
from __future__ import annotations

import argparse
import gzip
import json
import statistics
import sys
from pathlib import Path


def _way(r: dict) -> str:
    p, rl = r.get("fall_pitch_deg", 0.0), r.get("fall_roll_deg", 0.0)
    if abs(p) >= abs(rl):
        return "F" if p > 0 else "B"
    return "R" if rl > 0 else "L"      # roll + = left side up: the torso's top goes to the right


def _med(xs):
    xs = [x for x in xs if x == x]
    return statistics.median(xs) if xs else float("nan")


def rows(label: str, data: dict) -> list[dict]:
    groups: dict[tuple, list] = {}
    for r in data["runs"]:
        fam = "flat" if r["slope_deg"] == 0 else r["family"]
        groups.setdefault((fam, r["slope_deg"], r["mode"]), []).append(r)
    out = []
    for (fam, slope, mode), rs in sorted(groups.items()):
        rs.sort(key=lambda r: r["seed"])
        walked = [r for r in rs if not r["fell"]]
        falls = [f"{r['seed']}({'s' if r['fall_t_s'] < 0 else round(r['fall_t_s'], 1)}{_way(r)})"
                 for r in rs if r["fell"]]
        out.append({"label": label, "scenario": fam, "slope_deg": slope, "mode": mode,
                    "ok": sum(r["success"] for r in rs), "n": len(rs), "falls": " ".join(falls) or "—",
                    "roll_max": _med([r["torso_roll_max_deg"] for r in walked]),
                    "pitch_max": _med([r["torso_pitch_max_deg"] for r in walked]),
                    "tilt_rms": _med([r["tilt_rms_deg"] for r in walked]),
                    "progress": _med([r["progress_m"] for r in rs])})
    return out


def table(all_rows: list[dict]) -> str:
    lines = ["| scenario | slope | run | ok | falls: seed(walk s, way) | roll max | pitch max | tilt rms | progress |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in sorted(all_rows, key=lambda r: (r["scenario"] != "flat", r["scenario"], r["slope_deg"])):
        lines.append(f"| {r['scenario']} | {r['slope_deg']:.0f}° | {r['label']} | {r['ok']}/{r['n']} | {r['falls']} | "
                     f"{r['roll_max']:.1f}° | {r['pitch_max']:.1f}° | {r['tilt_rms']:.2f}° | {r['progress']:.2f} m |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="LABEL=JSON")
    ap.add_argument("--md", help="also write the table here")
    a = ap.parse_args(argv)
    all_rows = []
    for item in a.runs:
        label, sep, path = item.partition("=")
        if not sep:
            ap.error(f"{item!r}: need LABEL=path.json")
        raw = Path(path).read_bytes()
        all_rows += rows(label, json.loads(gzip.decompress(raw) if path.endswith(".gz") else raw))
    text = table(all_rows) + "\n\nWay: F forward, B backward, L to the left, R to the right; s = standing, before the walk. " \
        "roll/pitch max, tilt rms: median over the seeds that did not fall; progress: median over all.\n"
    print(text)
    if a.md:
        Path(a.md).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
