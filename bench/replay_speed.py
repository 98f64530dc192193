"""replay-pipeline speed and equal output, two source trees side by side (issue 18).

    .venv/bin/python bench/replay_speed.py [--base main] [--rounds 3] [--up-seconds 28 | --up FILE]
                                           [--out bench/results/replay_speed.md]

Inputs (built once, in this process, with this tree's code; both trees replay the same files):

- ``walk``: the kinematic walk's raw IMU of tests/golden (8 s, 1600 samples; the input of
  bench/speed.py's replay line);
- ``up``: a recording of ``robovie up --record-dir`` (``--up-seconds`` of the simulated robot
  standing and walking on a private port base, every service's topics; or ``--up FILE``);
- ``awkward``: ``up`` with bad input (:func:`awkward`): dropouts, a 0.6 s gap, the bridge
  restarting (a new pub_id, seq from 0), a duplicate, two samples out of order, a forged
  future ``t``, a stale ``t``, ADC-rail and all-zero reads, an undecodable payload and a
  gap in the truth.

Each round runs one child process per tree (``base``: ``git archive`` of ``--base`` put first
on PYTHONPATH; ``now``: this tree), alternating. A child imports the stages first (as a
second replay in a process, or bench/speed.py, sees them), then times
:func:`robovie.recorder.replay_pipeline` (the command's function, the command's pipeline) on
each input, best of ``--reps``, in CPU seconds of this process (``time.process_time``: the
other sessions' turns on the shared machine are left out, their cache pressure is not). With
the publisher id fixed (``bus._IDENTITY``: it is drawn per process), every message of the
output recording — topic, log time, publish time, sequence, payload bytes, read with the
repo's reader — is hashed: the trees' digests must be equal. ``robovie replay-pipeline`` as a
command (a fresh process: Python, imports, numba's cached kernels, configs, the replay) is
timed too, by the child's CPU seconds.

Writes the report (markdown) and its .json beside it.
"""
from __future__ import annotations

import argparse
import glob
import hashlib
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from speed import unpack_base     # bench/speed.py: the same git-archive unpacking of a tree

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
GOLDEN = REPO / "tests" / "golden"
FIXED_ID = "0123456789abcdef"


# -- inputs (parent, this tree) ---------------------------------------------------------------
def walk_recording(path: Path) -> Path:
    from robovie import bus
    from robovie.recorder.writer import McapRecorder
    sys.path.insert(0, str(GOLDEN))
    import traces
    rec = McapRecorder(path)
    for t, key, msg in traces.load("sim_walk_tilt")["messages"]:
        if key == bus.IMU_RAW:
            rec.record(key, bus.encode(key, msg), int(round(t * 1e9)), decoded=msg)
    rec.close()
    return path


def up_recording(directory: Path, seconds: float, port_base: int = 7730) -> Path:
    """``robovie up --record-dir`` for ``seconds`` on a private port base and sim socket."""
    directory.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "robovie.cli", "up", "--record-dir", str(directory / "rec"),
           "--port-base", str(port_base), "--duration", str(seconds), "--sim-socket",
           str(directory / "sim.sock"), "--status-every", "0"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=seconds + 120)
    files = sorted(glob.glob(str(directory / "rec" / "*.mcap")))
    if not files:
        raise SystemExit("robovie up left no recording")
    return Path(files[0])


def awkward(src: Path, dst: Path) -> Path:
    """``src``'s raw IMU and truth with bad input (see the module docstring)."""
    from robovie import bus
    from robovie.recorder import McapRecorder, iter_messages
    msgs = [m for m in iter_messages(src, ("raw",)) if m.key in (bus.IMU_RAW, bus.SIM_TRUTH)]
    t0 = msgs[0].log_time_ns
    out, restart_seq = [], None
    for m in msgs:
        ts = (m.log_time_ns - t0) / 1e9
        msg = bus.decode(m.key, m.data)
        if m.key == bus.IMU_RAW:
            if (3 < ts < 8 and msg["seq"] % 37 == 5) or 10.0 < ts < 10.6 or 15.0 < ts < 15.3:
                continue                        # dropouts, a gap, the bridge restarting
            if ts >= 15.3:
                restart_seq = msg["seq"] if restart_seq is None else restart_seq
                msg["seq"] -= restart_seq
                msg["pub_id"] = "00ff00ff00ff00ff"
            if msg["seq"] == 700:
                msg["acc_x_counts"] = 32767
            if msg["seq"] == 900:
                msg["acc_x_counts"] = msg["acc_y_counts"] = msg["acc_z_counts"] = 0
            if msg["seq"] == 1000:
                msg["t"] += 1e6
            if msg["seq"] == 1100:
                msg["t"] -= 5.0
            data = bus.encode(m.key, msg)
        else:
            if 18 < ts < 19.5:
                continue
            data = m.data
        out.append([m.key, data, m.log_time_ns, m.publish_time_ns])
        if m.key == bus.IMU_RAW and msg["seq"] == 500:
            out.append([m.key, data, m.log_time_ns + 1000, m.publish_time_ns])
        if m.key == bus.IMU_RAW and msg["seq"] == 1200:
            out.append([m.key, b"\x93garbage", m.log_time_ns + 500, m.publish_time_ns])
    idx = [k for k, o in enumerate(out) if o[0] == bus.IMU_RAW]
    a, b = idx[len(idx) // 2], idx[len(idx) // 2 + 1]
    out[a], out[b] = out[b], out[a]
    out[a][2], out[b][2] = out[b][2], out[a][2]
    rec = McapRecorder(dst)
    for key, data, lt, pt in out:
        rec.record(key, data, lt, pt)
    rec.close()
    return dst


# -- child: one tree ----------------------------------------------------------------------------
def digest(path) -> tuple[str, int]:
    from robovie.recorder import read_messages
    h, n = hashlib.sha256(), 0
    for m in read_messages(path).messages:
        h.update(f"{m.topic} {m.log_time_ns} {m.publish_time_ns} {m.sequence} ".encode() + m.data + b"\n")
        n += 1
    return h.hexdigest(), n


def child(out_json: str, inputs: dict, reps: int) -> int:
    from robovie import bus
    bus._IDENTITY._pid, bus._IDENTITY._id = os.getpid(), FIXED_ID
    import robovie
    from robovie.recorder import replay_pipeline
    from robovie.stages.pipeline import offline_pipeline
    offline_pipeline((), walk="default")
    res = {"robovie_file": robovie.__file__, "inputs": {}}
    with tempfile.TemporaryDirectory() as td:
        for name, src in inputs.items():
            best, dst = None, Path(td) / f"{name}.mcap"
            for _ in range(reps):
                if dst.exists():
                    dst.unlink()
                c0 = time.process_time()
                r = replay_pipeline(src, dst, lambda **kw: offline_pipeline((), walk="default", **kw))
                c = time.process_time() - c0
                best = c if best is None else min(best, c)
            d, n = digest(dst)
            res["inputs"][name] = {"duration_s": r["duration_s"], "cpu_s": best, "rt_cpu": r["duration_s"] / best,
                                   "digest": d, "messages": n, "inputs": r["inputs"], "outputs": r["outputs"],
                                   "dropped": r["dropped"], "refused": r["refused"]}
        # the command, a fresh process
        for name, src in inputs.items():
            dst = Path(td) / f"{name}.cli.mcap"
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run([sys.executable, "-m", "robovie.cli", "replay-pipeline", str(src), "-o", str(dst)],
                           check=True, capture_output=True)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
            res["inputs"][name]["cli_cpu_s"] = cpu
            res["inputs"][name]["cli_rt_cpu"] = res["inputs"][name]["duration_s"] / cpu
    Path(out_json).write_text(json.dumps(res))
    return 0


# -- parent ---------------------------------------------------------------------------------------
def run_child(src: Path | None, inputs: dict, reps: int) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src if src is not None else REPO / "src") + os.pathsep + env.get("PYTHONPATH", "")
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
        out = fh.name
    subprocess.run([sys.executable, __file__, "--child", out, "--reps", str(reps),
                    "--inputs-json", json.dumps({k: str(v) for k, v in inputs.items()})], check=True, env=env)
    r = json.loads(Path(out).read_text())
    os.unlink(out)
    return r


def report(base: list, now: list, args, load: str, base_sha: str) -> str:
    def best(runs, name, k, low=True):
        vals = [r["inputs"][name][k] for r in runs]
        return min(vals) if low else max(vals)
    L = ["# replay-pipeline: before and after, the same inputs, equal output (issue 18)", "",
         f"`bench/replay_speed.py --base {args.base} --rounds {args.rounds} --reps {args.reps}`: base `{base_sha}` "
         f"and this tree alternating in child processes, each figure the best of {args.rounds} rounds × "
         f"{args.reps} runs; load average at the start {load} (2 cores, shared).", "",
         "| input | recorded s | messages out | base CPU s | now CPU s | base × real time | now × real time "
         "| speed-up | output equal | command base × | command now × |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in now[0]["inputs"]:
        n0 = now[0]["inputs"][name]
        digests = {r["inputs"][name]["digest"] for r in base + now}
        bc, nc = best(base, name, "cpu_s"), best(now, name, "cpu_s")
        L.append(f"| {name} | {n0['duration_s']:.1f} | {n0['messages']} | {bc:.3f} | {nc:.3f} | "
                 f"{n0['duration_s'] / bc:.1f}× | {n0['duration_s'] / nc:.1f}× | {bc / nc:.2f}× | "
                 f"{'yes' if len(digests) == 1 else '**NO**'} | "
                 f"{best(base, name, 'cli_rt_cpu', low=False):.1f}× | {best(now, name, 'cli_rt_cpu', low=False):.1f}× |")
    L += ["", "(× real time: recorded seconds per CPU second of the replay in a process that has the stages "
          "imported; command: `robovie replay-pipeline IN -o OUT` as a fresh process, its whole CPU time, start "
          "included. Output equal: the sha-256 over every output message's topic, log and publish time, "
          "sequence and payload bytes is the same in every run of both trees.)", ""]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--inputs-json", help=argparse.SUPPRESS)
    ap.add_argument("--base", default="main")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--up", help="a recording of `robovie up` (default: make one)")
    ap.add_argument("--up-seconds", type=float, default=28.0)
    ap.add_argument("--out", default=str(HERE / "results" / "replay_speed.md"))
    args = ap.parse_args(argv)
    if args.child:
        return child(args.child, json.loads(args.inputs_json), args.reps)
    load = " ".join(Path("/proc/loadavg").read_text().split()[:3]) if Path("/proc/loadavg").exists() else "?"
    work = Path(tempfile.mkdtemp(prefix="robovie-replay-speed-"))
    up = Path(args.up) if args.up else up_recording(work / "up", args.up_seconds)
    inputs = {"walk": walk_recording(work / "walk.mcap"), "up": up, "awkward": awkward(up, work / "awkward.mcap")}
    base_src = unpack_base(args.base)
    base_sha = base_src.parent.name.rsplit("-", 1)[-1]
    base, now = [], []
    for r in range(args.rounds):
        for tag, src, runs in (("base", base_src, base), ("now", None, now)):
            print(f"round {r + 1}: {tag}", file=sys.stderr, flush=True)
            runs.append(run_child(src, inputs, args.reps))
        assert base[-1]["robovie_file"].startswith(str(base_src)) and not now[-1]["robovie_file"].startswith(
            str(base_src))
    text = report(base, now, args, load, base_sha)
    out = Path(args.out)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps({"base": base, "now": now, "load": load, "base_sha": base_sha},
                                                   indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
