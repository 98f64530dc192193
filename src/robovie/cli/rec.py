"""`robovie record | rec info | rec export | play | plot | replay-pipeline`."""
from __future__ import annotations

import functools
import json
import sys
import time


def _clear_errors(command: str):
    """Bad input (a missing or non-MCAP file, a bad option value, a recording the offline
    pipeline cannot use, a disk error) ends the command with one clear line on stderr and
    exit code 2, not a traceback."""
    def wrap(fn):
        @functools.wraps(fn)
        def run(args) -> int:
            from robovie.recorder import PipelineError, RecorderError
            try:
                return fn(args)
            except (FileNotFoundError, ValueError, PipelineError, RecorderError, OSError) as e:
                msg = str(e) or type(e).__name__
                print(f"robovie {command}: error: {msg}", file=sys.stderr)
                return 2
        return run
    return wrap


# ----------------------------------------------------------------------------- record

def add_record_arguments(p) -> None:
    p.add_argument("-o", "--output", help="MCAP file (default: recordings/robovie-<time>.mcap)")
    p.add_argument("--keys", nargs="+", metavar="PATTERN", help="key expressions (default: robovie/**)")
    p.add_argument("--duration", type=float, default=0.0,
                   help="record this many seconds, counted from the first sample (0: until Ctrl-C)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    from robovie.bus.session import add_zenoh_arguments
    add_zenoh_arguments(p)


def run_record(args) -> int:
    from robovie.stages.config import service_defaults
    from robovie.bus.service import Service
    from robovie.stages.recorder import run_recorder

    # a tool beside the pipeline: the recorder's config and loop, but no service's port slot
    # and its own name on the bus, so it runs next to `robovie up` (and its recorder), many at once
    svc = Service("recorder", service_defaults("recorder"), "robovie record", tool="record")
    argv = [x for s in args.set for x in ("--set", s)]
    for k in ("connect", "listen"):
        for e in getattr(args, k) or []:
            argv += [f"--{k}", e]
    if args.mode:
        argv += ["--mode", args.mode]
    if args.duration < 0 or args.duration != args.duration:
        print(f"robovie record: error: --duration must be ≥ 0 s, got {args.duration}", file=sys.stderr)
        return 2
    cfg = svc.configure(argv)
    return run_recorder(svc, cfg, out=args.output, keys=args.keys, duration_s=args.duration)


# ----------------------------------------------------------------------------- rec

def add_rec_arguments(p) -> None:
    sub = p.add_subparsers(dest="rec_command", metavar="info|export", required=True)
    i = sub.add_parser("info", help="keys, counts, rates, duration, gaps, losses")
    i.add_argument("file")
    i.add_argument("--json", action="store_true")
    e = sub.add_parser("export", help="one CSV (and Parquet, if pyarrow is installed) per key")
    e.add_argument("file")
    e.add_argument("--csv", required=True, metavar="DIR")
    e.add_argument("--parquet", action="store_true", help="also write Parquet (needs pyarrow)")


@_clear_errors("rec")
def run_rec(args) -> int:
    from robovie.recorder import export_csv, format_info, rec_info

    if args.rec_command == "info":
        info = rec_info(args.file)
        print(json.dumps(info, indent=2, default=str) if args.json else format_info(info))
        return 0
    files = export_csv(args.file, args.csv, parquet=True if args.parquet else None)
    for f in files:
        print(f)
    return 0


# ----------------------------------------------------------------------------- play

def add_play_arguments(p) -> None:
    p.add_argument("file")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--rate", type=float, default=1.0, help="timing scale (2 = twice as fast)")
    g.add_argument("--max", action="store_true",
                   help="as fast as the subscribers keep up, with no drop (flow control on their status)")
    p.add_argument("--loop", action="store_true")
    p.add_argument("--keys", nargs="+", metavar="PATTERN", help="replay only these key expressions")
    p.add_argument("--start", type=float, help="seconds from the recording's start")
    p.add_argument("--end", type=float, help="seconds from the recording's start")
    p.add_argument("--window", type=int, default=500,
                   help="--max: samples in flight per key before waiting for the subscribers")
    from robovie.bus.session import add_zenoh_arguments
    add_zenoh_arguments(p)


class FlowControl:
    """--max without loss: keep at most ``window`` samples per key ahead of the slowest
    subscriber, measured from the ``received`` counters in their status.

    A background thread keeps querying the subscribers' status, so the publishing loop
    never waits for a round trip; it only pauses while a key is more than ``window``
    samples ahead of the newest counters seen."""

    def __init__(self, session, window: int, query, period_s: float = 0.03):
        import threading
        if window < 1:
            raise ValueError(f"--window must be ≥ 1, got {window}")
        self.session, self.window, self.query, self.period_s = session, window, query, period_s
        self.baseline = self._received()
        self.latest = dict(self.baseline)
        self.sent: dict[str, int] = {}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._monitor, name="flow-control", daemon=True)
        self._thread.start()

    def _received(self) -> dict:
        from robovie import bus
        out: dict = {}
        for st in self.query(self.session, f"{bus.STATUS_PREFIX}/*", timeout_s=1.0):
            for key, v in st.get("inputs", {}).items():
                out[(st["service"], key)] = v["received"]
        return out

    def _monitor(self) -> None:
        while not self._stop.is_set():
            try:
                now = self._received()
            except Exception:  # a bus hiccup: keep the last counters, try again
                now = None
            if now is not None:
                with self._cond:
                    self.latest = now
                    self._cond.notify_all()
            self._stop.wait(self.period_s)

    def lag(self, key: str) -> int:
        lags = [self.sent.get(key, 0) - (n - self.baseline.get((svc, k), 0))
                for (svc, k), n in self.latest.items() if k == key]
        return max(lags, default=0)

    def sent_one(self, key: str) -> None:
        self.sent[key] = self.sent.get(key, 0) + 1
        if self.sent[key] % max(1, self.window // 4) == 0:
            with self._cond:
                while self.lag(key) > self.window and not self._stop.is_set():
                    self._cond.wait(0.5)

    def close(self) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._thread.join(timeout=3.0)


@_clear_errors("play")
def run_play(args) -> int:
    from robovie.recorder import Player, run
    from robovie.recorder.replay import prefetch
    from robovie.bus.tools import query_json, raw_publisher
    from robovie.bus.session import tool_session
    import signal
    import threading
    # Ctrl-C stops the playback where it is, then the session closes: a KeyboardInterrupt
    # raised while the Zenoh session opens (a loaded machine takes seconds) left the
    # process hanging at exit
    stop, flows = threading.Event(), []

    def on_sigint(*_):
        stop.set()
        for f in flows:        # --max: a wait for slow subscribers ends too
            f._stop.set()
    signal.signal(signal.SIGINT, on_sigint)
    player = Player(args.file, rate=args.rate, max_speed=args.max, loop=args.loop, keys=args.keys,
                    start_s=args.start, end_s=args.end)
    with tool_session(args) as s:
        pubs = {}
        time.sleep(0.5)  # let the session connect to the peers
        flow = FlowControl(s, args.window, query_json) if args.max and not stop.is_set() else None
        flows += [flow] if flow is not None else []
        pace = "as fast as the subscribers take it" if args.max else f"at {args.rate:g}x"
        print(f"playing {args.file} {pace}{', looping' if args.loop else ''} (Ctrl-C stops)", file=sys.stderr, flush=True)

        def publish(key: str, data: bytes) -> None:
            put = pubs.get(key)
            if put is None:
                put = pubs[key] = raw_publisher(s, key, block=args.max)
            put(data)
            if flow is not None:
                flow.sent_one(key)

        t0 = time.monotonic()
        import gc
        gc.collect()
        gc.freeze()   # a full collection over the read-ahead buffer would stall playback;
        gc.disable()  # replayed messages hold no reference cycles
        n = 0 if stop.is_set() else run(prefetch(player), publish, should_stop=stop.is_set)  # read ahead:
        # chunk parsing must not delay what is due
        dt = time.monotonic() - t0
        if flow is not None:
            flow.close()
        time.sleep(0.2)
    print(f"replayed {n} samples in {dt:.2f} s" + (" (cut-short recording)" if player.report.cut_short else ""),
          file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------- plot

def add_plot_arguments(p) -> None:
    p.add_argument("file")
    p.add_argument("-o", "--output", required=True, metavar="DIR")


@_clear_errors("plot")
def run_plot(args) -> int:
    from robovie.recorder.plots import plot_recording
    for f in plot_recording(args.file, args.output):
        print(f)
    return 0


# ----------------------------------------------------------------------------- replay-pipeline

def add_replay_pipeline_arguments(p) -> None:
    p.add_argument("file")
    p.add_argument("-o", "--output", required=True)
    p.add_argument("--walk", default="default", help="the walk the robot played")
    p.add_argument("--set", action="append", default=[], metavar="SERVICE:section.key=value",
                   help="override a stage's config key, e.g. fusion:filter.beta=0.2")
    p.add_argument("--strict", action="store_true",
                   help="stop at the first message the bus would refuse (default: drop and count it, as live)")


@_clear_errors("replay-pipeline")
def run_replay_pipeline(args) -> int:
    from robovie.recorder import replay_pipeline
    from robovie.stages.pipeline import OFFLINE, offline_pipeline

    from robovie.stages.config import pipeline_configs
    pipeline_configs(args.set, services=OFFLINE, walk=args.walk)   # a typo is refused before any work
    report = replay_pipeline(args.file, args.output,
                             lambda **kw: offline_pipeline(args.set, walk=args.walk, **kw), strict=args.strict)
    print(json.dumps(report, indent=2, default=str))
    for what, r in report["refused"].items():
        print(f"refused {r['count']} message(s) from {what} (first: {r['first']})", file=sys.stderr)
    return 0
