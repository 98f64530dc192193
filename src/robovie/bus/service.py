"""The service loop every robovie process shares. Only :mod:`robovie.bus`'s modules import
Zenoh; its ``__init__`` owns what the bytes mean (the contract).

A service is a short shell::

    svc = Service("fusion", HERE / "config.toml", __doc__)
    cfg = svc.configure(argv)              # --help, --config, --set, --connect, ...
    pub = svc.publisher(bus.ORIENT)
    svc.subscribe(bus.IMU_RAW, on_raw)     # on_raw(msg, meta) runs in the service loop
    svc.run()                              # until SIGINT/SIGTERM; closes the session

Zenoh callbacks only hand samples to a queue; decoding, the core's work and publishing
happen in the service's own loop, as do status queries and commands. Each service has a
liveliness token ``robovie/@alive/<name>`` and answers ``robovie/@status/<name>`` with JSON.
"""
from __future__ import annotations

import argparse
import collections
import faulthandler
import json
import logging
import os
import queue
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import zenoh

from robovie import __version__, bus
from robovie.bus.metrics import RateLimitedLog, RateMeter
from robovie.bus.session import add_zenoh_arguments, apply_zenoh_arguments, open_session
from robovie.config import ConfigError, common_defaults, layered, load_toml, merge, split_overrides

log = logging.getLogger("robovie")


@dataclass
class Meta:
    """What the runtime knows of a received sample besides its content."""

    key: str
    recv_time: float              # time.time() when the service loop took it
    zenoh_time: float | None      # the publisher's Zenoh timestamp, s
    payload: bytes


@dataclass
class _Sub:
    pattern: str
    handler: Callable
    raw: bool
    zsub: Any = None


@dataclass
class _KeyStats:
    received: int = 0
    dropped: int = 0
    last_recv: float | None = None
    meter: RateMeter = field(default_factory=RateMeter)


class Publisher:
    """Publishes validated messages on one key, with ``seq`` and a Zenoh timestamp."""

    def __init__(self, svc: "Service", key: str, block: bool = False):
        self.svc, self.key = svc, key
        self.seq = 0
        self.published = 0
        self.meter = RateMeter()
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self._pub = svc.session.declare_publisher(
            key, encoding=zenoh.Encoding(bus.ENCODING), congestion_control=cc)

    def put(self, msg: dict) -> bool:
        """Encode (validating) and publish; a message that fails validation is counted as
        an error and not sent."""
        pub, pub_id = bus.identity()
        msg = {**msg, "seq": self.seq, "pub": pub, "pub_id": pub_id}
        try:
            payload = bus.encode(self.key, msg)
        except bus.EncodeError as e:
            self.svc.count_error("encode", f"refusing to publish an invalid message: {e}")
            return False
        self.put_bytes(payload)
        return True

    def put_bytes(self, payload: bytes) -> None:
        """Publish already-encoded bytes (replay); counts as a publication."""
        self._pub.put(payload, timestamp=self.svc.session.new_timestamp())
        self.seq += 1
        self.published += 1
        self.meter.mark(time.time())


class Service:
    def __init__(self, name: str, defaults: str | Path | dict | None, description: str = "",
                 validate: Callable[[dict], None] | None = None, slot: str | None = None,
                 tool: str | None = None):
        """``tool``: run as a CLI tool beside a pipeline (``robovie record``) rather than as
        the service ``name``: configured as ``name``, but listening on no slot (a peer that
        connects to the pipeline's endpoints, so any number can run) and seen on the bus as
        ``<tool>-<pid>``, so its status and liveliness never stand in for the service's."""
        self.name = name
        self.slot = None if tool else (slot or name)
        self.bus_name = f"{tool}-{os.getpid()}" if tool else name
        bus.identify(self.bus_name)   # every message this process publishes says so (pub, pub_id)
        self.description = (description or "").strip()
        self._defaults_src = defaults
        self._validate = validate
        self.cfg: dict = {}
        self.session: zenoh.Session | None = None
        self.log = logging.getLogger(f"robovie.{name}")
        self._subs: list[_Sub] = []
        self._pubs: dict[str, Publisher] = {}
        self._commands: dict[str, tuple[Callable, Any]] = {}
        self._ticks: list[list] = []  # [period_s, next_due, fn]
        # SimpleQueue: put/get are C calls with one lock, no Condition and no per-wait lock
        # (queue.Queue cost more CPU per sample than the decode; bench/results/service_cpu.md)
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._stop = False
        self._started = time.time()
        self.state = "starting"
        self.state_detail = ""
        # tick_resyncs: a periodic task late by more than runtime.max_catchup_ticks skipped its
        # missed ticks and started a new schedule (a stall of the process, seen from inside)
        self.counters = collections.Counter(received=0, published=0, dropped=0, errors=0, tick_resyncs=0)
        self.drop_reasons: collections.Counter = collections.Counter()
        self.key_stats: dict[str, _KeyStats] = collections.defaultdict(_KeyStats)
        self.status_extra: Callable[[], dict] | None = None
        self._rlog: RateLimitedLog | None = None
        self._on_stop: list[Callable[[], None]] = []
        self._stop_requested_at: float | None = None
        self._status_q = None
        self.gate: bus.InputGate | None = None   # serve(): the admission check of every input

    # -- configuration -------------------------------------------------------------------
    def defaults(self) -> dict:
        base = common_defaults()
        src = self._defaults_src
        if src is None:
            return base
        own = src if isinstance(src, dict) else load_toml(src)
        for k, v in own.items():  # a service may not silently redefine the common sections
            if k in base:
                base = merge(base, {k: v})
            else:
                base[k] = v
        return base

    def argument_parser(self) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(prog=f"robovie-{self.name}", description=self.description,
                                    formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("--config", metavar="FILE", help="TOML file layered over the shipped defaults")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override one key, e.g. --set filter.beta=0.1 or --set SERVICE:filter.beta=0.1 (repeatable)")
        p.add_argument("--print-config", action="store_true", help="print the effective config and exit")
        p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
        add_zenoh_arguments(p)
        return p

    def configure(self, argv: list[str] | None = None,
                  parser: argparse.ArgumentParser | None = None) -> dict:
        p = parser or self.argument_parser()
        self.args = p.parse_args(argv)
        try:
            sets = split_overrides(self.args.set, [self.name], default=self.name)[self.name]
            cfg = layered(self.defaults(), self.args.config, sets, self._validate)
        except ConfigError as e:
            p.exit(2, f"robovie-{self.name}: {e}\n")
        cfg = apply_zenoh_arguments(cfg, self.args)
        if self.args.log_level:
            cfg["log"]["level"] = self.args.log_level
        if self.args.print_config:
            print(json.dumps(cfg, indent=2))
            p.exit(0)
        self.cfg = cfg
        logging.basicConfig(level=cfg["log"]["level"].upper(), stream=sys.stderr,
                            format=f"%(asctime)s {self.name} %(levelname)s %(message)s")
        self._rlog = RateLimitedLog(self.log, cfg["log"]["rate_limit_s"])
        return cfg

    # -- declarations (before run) ------------------------------------------------------
    def _ensure_session(self) -> zenoh.Session:
        if self.session is None:
            if not self.cfg:
                self.configure([])
            cfg = self.cfg
            if self.slot is None and not cfg["zenoh"].get("user"):
                # a tool (`robovie record`) still authenticates as its service in secure mode
                cfg = {**cfg, "zenoh": {**cfg["zenoh"], "user": self.name}}
            self.session = open_session(cfg, self.slot, who=f"robovie-{self.bus_name}")
        return self.session

    def publisher(self, key: str, block: bool = False) -> Publisher:
        self._ensure_session()
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = Publisher(self, key, block)
        return pub

    def subscribe(self, pattern: str, handler: Callable[[dict | bytes, Meta], None],
                  raw: bool = False) -> None:
        """``handler(msg, meta)`` runs in the service loop with the decoded message (or the
        bytes when ``raw``). Malformed samples never reach it: they are counted."""
        s = self._ensure_session()
        sub = _Sub(pattern, handler, raw)
        q = self._queue
        maxq = self.cfg["runtime"]["queue_max"]
        index = len(self._subs)

        # a key without wildcards is every sample's key: no str(key_expr) per sample
        fixed_key = None if ("*" in pattern or "$" in pattern) else pattern

        def on_sample(sample, _qsize=q.qsize, _put=q.put, _i=index, _key=fixed_key):
            # Zenoh thread: copy and hand over, nothing else
            if _qsize() >= maxq:
                self.drop_reasons["queue_full"] += 1
                self.counters["dropped"] += 1
                return
            _put((_i, _key or str(sample.key_expr), sample.payload.to_bytes(), sample.timestamp))

        sub.zsub = s.declare_subscriber(pattern, on_sample)
        self._subs.append(sub)

    def command(self, command: str, handler: Callable[[dict], dict]) -> None:
        """A queryable ``robovie/@cmd/<service>/<command>``: the query's JSON payload (or
        ``{}``) goes to ``handler`` in the service loop; its dict is the JSON reply. A
        ValueError from the handler becomes ``{"ok": false, "error": ...}``."""
        s = self._ensure_session()
        key = bus.cmd_key(self.bus_name, command)
        self._commands[key] = (handler, s.declare_queryable(key))

    def every(self, period_s: float, fn: Callable[[float], None]) -> None:
        """Call ``fn(now)`` every ``period_s`` from the service loop (drift-free schedule)."""
        self._ticks.append([period_s, time.monotonic() + period_s, fn])

    def set_state(self, state: str, detail: str = "") -> None:
        if state != self.state:  # a detail that changes every tick (ages) is status, not news
            self.log.info("state: %s%s", state, f" ({detail})" if detail else "")
        self.state, self.state_detail = state, detail

    def count_drop(self, key: str, reason: str, message: str = "") -> None:
        self.counters["dropped"] += 1
        self.drop_reasons[reason] += 1
        self.key_stats[key].dropped += 1
        if self._rlog:
            self._rlog(logging.WARNING, reason, f"dropped a sample on {key}: {message or reason}")

    def log_notices(self, gate: "bus.InputGate") -> None:
        """The gate's once-per-publisher news (a second publisher: a warning)."""
        for level, text in gate.take_notices():
            self.log.log(logging.WARNING if level == "warning" else logging.INFO, "%s", text)

    def count_error(self, reason: str, message: str) -> None:
        self.counters["errors"] += 1
        if self._rlog:
            self._rlog(logging.ERROR, reason, message)

    def stop(self, *_: Any) -> None:
        if not self._stop:
            self._stop_requested_at = time.monotonic()
            # Wake the loop with an item. Run as a signal handler, this executes inside the loop's
            # SimpleQueue.get(timeout): CPython 3.11's get, interrupted there near its deadline,
            # goes on with a negative timeout, which means "wait forever" (its lock acquire lacks
            # the check threading's has), so a service with no input in flight never saw the stop
            # (seen: fusion after the bridge had gone, killed by the launcher 3 s later). An item
            # in the queue ends that wait at once.
            self._queue.put(None)
        self._stop = True

    # -- status --------------------------------------------------------------------------
    def status(self) -> dict:
        now = time.time()
        self.counters["published"] = sum(p.published for p in self._pubs.values())
        st = {
            "service": self.bus_name, "version": __version__, "pid": os.getpid(),
            "state": self.state, "detail": self.state_detail,
            "uptime_s": round(now - self._started, 3),
            "counters": dict(self.counters), "drop_reasons": dict(self.drop_reasons),
            "inputs": {k: {"received": v.received, "dropped": v.dropped,
                           "rate_hz": round(v.meter.rate(now), 2),
                           "age_s": None if v.last_recv is None else round(now - v.last_recv, 4)}
                       for k, v in self.key_stats.items()},
            "outputs": {k: {"published": p.published, "seq": p.seq,
                            "rate_hz": round(p.meter.rate(now), 2)} for k, p in self._pubs.items()},
            "config": self.cfg,
        }
        st["publisher"] = dict(zip(("pub", "pub_id"), bus.identity()))
        if self.gate is not None:
            # who publishes each input: a second publisher on a key shows here (issue 16)
            for k, g in self.gate.status(now).items():
                st["inputs"].setdefault(k, {}).update(g)
            st["second_publishers"] = sorted(
                k for k, g in self.gate.publishers.items() if len(g) > 1 and any(
                    pid != self.gate.owner.get(k) and now - p.last_recv <= self.gate.owner_silence_s
                    for pid, p in g.items()))
        if self.status_extra is not None:
            try:
                st["extra"] = self.status_extra()
            except Exception as e:  # status must always answer
                st["extra"] = {"error": repr(e)}
        return st

    # -- the loop ------------------------------------------------------------------------
    def _dispatch(self, item) -> None:
        if item is None:                  # stop()'s wake-up
            return
        index, key, payload, zts = item
        sub = self._subs[index]
        now = time.time()
        ks = self.key_stats[key]
        ks.received += 1
        ks.last_recv = now
        ks.meter.mark(now)
        self.counters["received"] += 1
        meta = Meta(key, now, None if zts is None else zts.get_time().timestamp(), payload)
        if sub.raw:
            msg: Any = payload
        else:
            try:
                msg = bus.decode(key, payload)
            except bus.DecodeError as e:
                self.count_drop(key, e.kind, str(e))   # malformed, unknown_joint
                return
        try:
            sub.handler(msg, meta)
        except Exception as e:
            self.count_error("handler", f"handler for {key} failed: {e!r}")
            self.log.debug("traceback", exc_info=True)

    def _serve_queries(self) -> None:
        while True:
            q = self._status_q.try_recv()
            if q is None:
                break
            # reply on our own key: replies to robovie/@status/* must not collapse into one
            q.reply(bus.status_key(self.bus_name), json.dumps(self.status(), default=str),
                    encoding=zenoh.Encoding("application/json"))
        for key, (handler, zq) in self._commands.items():
            while True:
                q = zq.try_recv()
                if q is None:
                    break
                try:
                    body = q.payload.to_bytes() if q.payload is not None else b""
                    req = json.loads(body) if body else {}
                    if not isinstance(req, dict):
                        raise ValueError("command payload must be a JSON object")
                    rep = handler(req)
                    rep = {"ok": True, **(rep or {})}
                except (ValueError, TypeError, KeyError) as e:
                    rep = {"ok": False, "error": str(e)}
                except Exception as e:
                    self.count_error("command", f"command {key} failed: {e!r}")
                    rep = {"ok": False, "error": repr(e)}
                q.reply(q.key_expr, json.dumps(rep, default=str),
                        encoding=zenoh.Encoding("application/json"))

    def run(self) -> int:
        s = self._ensure_session()
        signal.signal(signal.SIGINT, self.stop)
        signal.signal(signal.SIGTERM, self.stop)
        # SIGUSR1 prints every thread's stack on stderr, from C, even while the loop is stuck in
        # a call no signal ends: `robovie up` asks for it before it kills a process that did not
        # stop (a killed bridge leaves its offsets on the board; where did it wait?)
        faulthandler.register(signal.SIGUSR1, all_threads=True)
        launcher = launcher_pid()
        if launcher is not None and not follow_launcher():
            self.log.warning("the launcher that started this process is gone: stopping")
            self.stop()
        token = s.liveliness().declare_token(bus.alive_key(self.bus_name))
        self._status_q = s.declare_queryable(bus.status_key(self.bus_name))
        if self.state == "starting":
            self.set_state("running")
        poll = self.cfg["runtime"]["poll_s"]
        get, empty, dispatch, monotonic = self._queue.get, self._queue.empty, self._dispatch, time.monotonic
        queries_due = 0.0
        try:
            while not self._stop:
                now_m = monotonic()
                due = queries_due
                for t in self._ticks:
                    if t[1] < due:
                        due = t[1]
                try:
                    item = get(timeout=min(poll, max(0.0, due - now_m)))
                except queue.Empty:
                    item = None
                if item is not None:
                    dispatch(item)
                    for _ in range(256):  # drain a burst before serving the rest
                        if empty():
                            break
                        dispatch(get())
                now_m = monotonic()
                for t in self._ticks:
                    if now_m >= t[1]:
                        t[1] += t[0]
                        # A short stall (scheduler, GC) is caught up so the average rate
                        # holds; after a long one the missed ticks are skipped, not burst.
                        if now_m - t[1] > self.cfg["runtime"]["max_catchup_ticks"] * t[0]:
                            t[1] = now_m + t[0]
                            self.counters["tick_resyncs"] += 1
                        try:
                            t[2](time.time())
                        except Exception as e:
                            self.count_error("tick", f"periodic task failed: {e!r}")
                            self.log.debug("traceback", exc_info=True)
                if now_m >= queries_due:
                    # Status queries and commands wait at most poll_s, as when idle; polling
                    # every queryable after every sample cost more than the sample did.
                    queries_due = now_m + poll
                    self._serve_queries()
                    if launcher is not None and os.getppid() != launcher and not self._stop:
                        # the backstop of the kernel's SIGTERM (follow_launcher): reparented
                        self.log.warning("the launcher that started this process is gone: stopping")
                        self.stop()
        finally:
            self.set_state("stopping")
            for fn in self._on_stop:
                try:
                    fn()
                except Exception as e:
                    self.log.error("stop hook failed: %r", e)
            token.undeclare()
            s.close()
            self.session = None
            if self._stop_requested_at is not None:
                self.log.info("stopped %.3f s after the request", time.monotonic() - self._stop_requested_at)
        return 0

    def serve(self, stage) -> int:
        """Run a pipeline stage (the protocol of :mod:`robovie.stages.pipeline`) on the bus:
        each input key's decoded messages go to ``stage.on(key, msg, now)``, its periodic
        ``tick(now)`` runs every ``1/tick_hz``, what either returns is published, the
        stage's state, commands and status are the service's. The in-process pipeline
        drives the same methods, so live and offline runs share one path."""
        for key in stage.outputs:
            self.publisher(key)

        def emit(outs) -> None:
            for key, msg in outs:
                self.publisher(key).put(msg)
                if key.startswith(bus.EVENTS + "/") and msg.get("kind") == "fall":
                    self.log.warning("fall detected: %s", msg.get("detail", ""))
            st = stage.state()
            if st is not None:
                self.set_state(*st)

        gate = self.gate = bus.InputGate(self.cfg["bus"], self.name)

        def handler(key):
            def on_msg(msg, meta):
                try:
                    gate.admit(key, msg, meta.recv_time)   # future, stale, second_publisher
                    emit(stage.on(key, msg, meta.recv_time))
                except bus.Dropped as e:
                    self.count_drop(key, e.reason, e.message)
                finally:
                    if gate.notices:
                        self.log_notices(gate)
            return on_msg

        for key in stage.inputs:
            self.subscribe(key, handler(key))
        if getattr(stage, "tick_hz", None):
            self.every(1.0 / stage.tick_hz, lambda now: emit(stage.tick(now)))
        for name, fn in stage.commands().items():
            self.command(name, fn)
        self.status_extra = stage.status
        if hasattr(stage, "shutdown"):
            self.on_stop(lambda: self.log.info("%s on exit: %s", stage.shutdown_note, stage.shutdown()))
        return self.run()

    def on_stop(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` in the loop's thread after the last sample, before the session closes."""
        self._on_stop.append(fn)


LAUNCHER_PID_ENV = "ROBOVIE_LAUNCHER_PID"   # set by `robovie up` for the processes it starts


def launcher_pid() -> int | None:
    """The pid of the `robovie up` that started this process, or None (compose, by hand)."""
    want = os.environ.get(LAUNCHER_PID_ENV, "")
    return int(want) if want.isdigit() else None


def follow_launcher() -> bool:
    """A process started by `robovie up` gets SIGTERM when the launcher dies (Linux
    PR_SET_PDEATHSIG), so a launcher killed (kill -9, a crash) leaves no pipeline behind holding
    its ports and the robot, and the bridge still zeroes the offsets on its way out. False if
    the launcher is already gone (it died before this call); True otherwise, and where the
    variable is not set (compose, a service started by hand) or the OS has no such call."""
    want = launcher_pid()
    if want is None:
        return True
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)     # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return True
    return os.getppid() == want


def service_argv(args) -> list[str]:
    """The command-line options a CLI command hands on to its :class:`Service` (``--set``,
    ``--config``, the Zenoh endpoints and mode, ``--log-level``), for the commands that run a
    service in-process from their own parser (``robovie sim``, ``robovie foxglove``)."""
    argv: list[str] = []
    for s in args.set or []:
        argv += ["--set", s]
    if args.config:
        argv += ["--config", args.config]
    for k in ("connect", "listen"):
        for e in getattr(args, k, None) or []:
            argv += [f"--{k}", e]
    if getattr(args, "mode", None):
        argv += ["--mode", args.mode]
    if getattr(args, "log_level", None):
        argv += ["--log-level", args.log_level]
    return argv


def exit_now(code: int) -> None:
    """End a service process once its loop has returned (session closed, files closed):
    flush and leave without the interpreter's slow teardown of numpy/scipy/Zenoh threads,
    which under load can take longer than the 1 s a stop is allowed."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(int(code or 0))

