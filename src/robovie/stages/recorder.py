"""The recorder's loop (service and `robovie record` share it): every sample on the
recorded key expressions into a crash-safe MCAP file, with the live services' effective
configs and the robot's calibration as metadata."""
from __future__ import annotations

import datetime as dt
import time
from pathlib import Path

from robovie.recorder import McapRecorder, RecorderError, build_metadata, format_summary


def output_path(rc: dict, explicit: str | None = None) -> Path:
    if explicit:
        return Path(explicit)
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path(rc["directory"]) / f"{rc['prefix']}-{stamp}.mcap"


def calibration_text(path: str) -> str | None:
    # from the calibration module, not the fusion stage: the recorder runs no fusion kernel
    # and must not load them (issue 18: ~1 s of CPU at every recorder start)
    from robovie.calibration import default_calibration_path
    p = Path(path or default_calibration_path())
    try:
        return p.read_text()
    except OSError:
        return None


class ConfigCapture:
    """Keeps the recording's ``config/<service>`` metadata up to date from a background
    thread: every ``period_s`` it lists the live services (liveliness tokens) and asks the
    ones not yet captured, or restarted since (new pid), for their status; each new or
    changed effective config becomes a metadata record. Services that start after the
    recorder (the usual case under ``robovie up``) are therefore recorded too. The thread
    only queries; the service loop is never blocked by it."""

    def __init__(self, session, rec, own_name: str, period_s: float, log, query, alive):
        import threading
        self.session, self.rec, self.own, self.period_s, self.log = session, rec, own_name, period_s, log
        self._query, self._alive = query, alive
        self.texts: dict[str, str] = {}
        self.pids: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="config-capture", daemon=True)

    def offer(self, status: dict) -> bool:
        """Record one status reply's config if it is new or changed; True if written."""
        import json
        name = status.get("service")
        cfg = status.get("config")
        if not name or name == self.own or not isinstance(cfg, dict):
            return False
        self.pids[name] = status.get("pid")
        text = json.dumps(cfg, sort_keys=True)
        if self.texts.get(name) == text:
            return False
        self.rec.add_metadata(f"config/{name}", {"json": text, "pid": str(status.get("pid")),
                                                   "version": str(status.get("version"))})
        self.texts[name] = text
        return True

    def sweep(self, timeout_s: float = 1.0) -> None:
        from robovie import bus
        for name in self._alive(self.session, timeout_s):
            if name == self.own:
                continue
            for st in self._query(self.session, bus.status_key(name), timeout_s=timeout_s):
                if name not in self.texts or st.get("pid") != self.pids.get(name):
                    self.offer(st)

    def _run(self) -> None:
        from robovie.recorder import RecorderError
        while not self._stop.wait(self.period_s):
            try:
                self.sweep()
            except RecorderError:
                return  # the recording stopped; the loop reports why
            except Exception as e:  # a bus hiccup must not end the capture
                self.log.debug("config capture: %r", e)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=3.0)


def run_recorder(svc, cfg: dict, out: str | None = None, keys: list[str] | None = None,
                 duration_s: float = 0.0) -> int:
    """Declare subscriptions, record until stopped; returns the process exit code
    (0, 3: could not start, 4: recording failed — full disk, I/O error).

    ``duration_s`` (``robovie record --duration``): the recording covers that long from the
    first sample, by the publishers' Zenoh timestamps, so the time spent connecting and
    asking for configs is not taken out of it: a sample stamped at or after the first
    one's time + ``duration_s`` is not recorded, and recording stops once the loop's clock
    passes that end by ``recorder.duration_grace_s`` (what was in flight has arrived)."""
    import json

    from robovie import bus
    from robovie.bus.tools import alive_services, query_json
    rc = cfg["recorder"]
    path = output_path(rc, out)
    session = svc._ensure_session()
    time.sleep(rc["status_wait_s"])  # let the services started with us come up
    statuses = [d for d in query_json(session, f"{bus.STATUS_PREFIX}/*", timeout_s=rc["status_wait_s"])
                if d.get("service") and d.get("service") != svc.bus_name]
    configs = {svc.name: json.dumps(cfg, sort_keys=True)}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        rec = McapRecorder(path, chunk_size=rc["chunk_size_bytes"], compression=rc["compression"] or None,
                           split_bytes=rc["split_bytes"] or None, split_seconds=rc["split_seconds"] or None,
                           flush_seconds=rc["flush_seconds"],
                           metadata=build_metadata(configs, calibration_text(rc["calibration"])))
    except (RecorderError, OSError) as e:
        svc.log.error("cannot record: %s", e)
        return 3
    failed = {"error": None}
    capture = ConfigCapture(session, rec, svc.bus_name, rc["config_poll_s"], svc.log, query_json, alive_services)

    def fail(e: RecorderError) -> None:  # full disk, I/O error: stop, keep what was written
        if failed["error"]:
            return
        failed["error"] = str(e)
        svc.set_state("failed", str(e))
        svc.log.error("%s; stopping (everything before it stays readable)", e)
        svc.stop()

    try:
        for st in statuses:
            capture.offer(st)
    except RecorderError as e:
        fail(e)
    svc.log.info("recording %s to %s (configs of: %s)", ", ".join(keys or rc["keys"]), path,
                 ", ".join(sorted(capture.texts)) or "no service answered yet")

    # A recorder keeps what it received: samples a stage would refuse (from the future, stale,
    # from a second publisher) are recorded all the same, and counted here and in its status.
    gate = svc.gate = bus.InputGate(cfg["bus"], svc.name)
    window = {"end": None}   # the first sample's time + duration_s, once it has come

    def on_sample(payload: bytes, meta) -> None:
        if failed["error"]:
            return
        if duration_s:
            t = meta.zenoh_time if meta.zenoh_time is not None else meta.recv_time
            if window["end"] is None:
                window["end"] = t + duration_s
                svc.log.info("first sample: recording %g s from it", duration_s)
            elif t >= window["end"]:
                return
        try:
            msg = bus.decode(meta.key, payload)
        except bus.DecodeError:
            msg = None          # recorded on <key>/@invalid by the writer
        if msg is not None:
            gate.observe(meta.key, msg, meta.recv_time)
            if gate.notices:
                svc.log_notices(gate)
        try:
            rec.record(meta.key, payload, int(meta.recv_time * 1e9), decoded=msg)
        except RecorderError as e:
            fail(e)

    def poll(now):
        if window["end"] is not None and now >= window["end"] + rc["duration_grace_s"]:
            svc.stop()
        if not failed["error"]:
            try:
                rec.poll()
            except RecorderError as e:
                fail(e)

    def finish():
        try:
            capture.stop()
        finally:
            _close()

    def _close():
        try:
            summary = rec.close()
            print(format_summary(summary), flush=True)
        except RecorderError as e:
            svc.log.error("closing the recording: %s", e)

    for k in keys or rc["keys"]:
        svc.subscribe(k, on_sample, raw=True)
    svc.every(0.25, poll)
    svc.status_extra = lambda: {"path": str(rec.path), "error": failed["error"],
                                "configs": sorted(capture.texts), **_short(rec.summary()),
                                "recorded_but_flagged": dict(gate.counts)}
    svc.on_stop(finish)
    if rc["config_poll_s"] > 0:
        capture.start()
    if not failed["error"]:
        svc.set_state("recording", str(path))
    svc.run()
    return 4 if failed["error"] else 0


def _short(summary: dict) -> dict:
    keys = summary.get("keys", {})
    return {"keys": {k: {**{f: v.get(f) for f in ("count", "lost", "gaps", "restarts") if f in v},
                         "publishers": {pid: {f: p.get(f) for f in ("pub", "count", "lost", "gaps", "restarts")}
                                        for pid, p in (v.get("publishers") or {}).items()}}
                     for k, v in keys.items()}} if isinstance(keys, dict) else {}
