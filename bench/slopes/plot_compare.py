"""Success rate against slope per scenario for several bench/slopes/run.py outputs in one plot,
e.g. corrections off / the defaults before / the tuned defaults (issue 19), with the thesis'
figures marked (bench/slopes/config.toml [thesis]).

    .venv/bin/python bench/slopes/plot_compare.py LABEL=out.json[.gz][:MODE] ... --out plot.png

MODE picks one mode of a file (off | on | oracle; default: every mode in it, labelled
``LABEL MODE``). A slope's rate is the share of that file's runs at it that succeeded.
"""
from __future__ import annotations

import argparse
import collections
import gzip
import json
import sys
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from run import FAMILIES, thesis_panel  # noqa: E402  (the bench's own scenario names and panel)


def _load(path: str) -> dict:
    raw = gzip.open(path, "rt").read() if path.endswith(".gz") else Path(path).read_text()
    return json.loads(raw)


def curves(runs: list, mode: str | None) -> dict:
    """{(family, mode): {slope: rate}} over the runs (a family's 0° runs are its flat ground)."""
    n, ok = collections.Counter(), collections.Counter()
    for r in runs:
        if mode is not None and r["mode"] != mode:
            continue
        k = (r["family"], r["mode"], float(r["slope_deg"]))
        n[k] += 1
        ok[k] += bool(r["success"])
    out: dict = collections.defaultdict(dict)
    for (fam, m, s) in sorted(n):
        out[(fam, m)][s] = ok[(fam, m, s)] / n[(fam, m, s)]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", metavar="LABEL=FILE[:MODE]")
    ap.add_argument("--out", required=True, metavar="PNG")
    ap.add_argument("--config", default=str(HERE / "config.toml"), help="for the thesis' figures")
    a = ap.parse_args(argv)
    thesis = tomllib.loads(Path(a.config).read_text())["thesis"]
    series = []
    for spec in a.runs:
        label, _, rest = spec.partition("=")
        path, _, mode = rest.rpartition(":") if rest.rsplit(":", 1)[-1] in ("off", "on", "oracle") else (rest, "", "")
        for (fam, m), c in curves(_load(path)["runs"], mode or None).items():
            series.append((label if mode else f"{label} {m}", fam, c))
    fams = [f for f in FAMILIES if any(s[1] == f for s in series)]
    # every family's runs start at 0° in the grid; a family missing its own 0° takes the flat runs
    flat = {lab: c[0.0] for lab, fam, c in series if 0.0 in c}

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(fams), figsize=(3.3 * len(fams), 3.3), sharey=True, squeeze=False)
    labels = list(dict.fromkeys(s[0] for s in series))
    markers = "osd^vx*"
    for ax, fam in zip(axes[0], fams):
        for i, lab in enumerate(labels):
            c = next((c for l2, f2, c in series if l2 == lab and f2 == fam), None)
            if c is None:
                continue
            c = dict(c)
            if 0.0 not in c and lab in flat:
                c[0.0] = flat[lab]
            xs = sorted(c)
            ax.plot(xs, [c[x] for x in xs], marker=markers[i % len(markers)], lw=1, label=lab)
        thesis_panel(ax, fam, thesis)
    axes[0][0].set_ylabel("share of seeds that walked")
    axes[0][0].legend(fontsize=7)
    fig.suptitle("success vs slope (grey: thesis predefined ':' / corrected '--')", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
