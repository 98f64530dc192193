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
    from robovie.stages.fusion import default_calibration_path
    p = Path(path or default_calibration_path())
    try:
        return p.read_text()
    except OSError:
        return None


def run_recorder(svc, cfg: dict, out: str | None = None, keys: list[str] | None = None) -> int:
    """Declare subscriptions, record until stopped; returns the process exit code."""
    from robovie import bus
    from robovie.runtime import query_json

    rc = cfg["recorder"]
    path = output_path(rc, out)
    session = svc._ensure_session()
    time.sleep(rc["status_wait_s"])  # let the services started with us come up
    configs = {d["service"]: d.get("config", {})
               for d in query_json(session, f"{bus.STATUS_PREFIX}/*", timeout_s=rc["status_wait_s"])
               if d.get("service") and d.get("service") != svc.name}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        rec = McapRecorder(path, chunk_size=rc["chunk_size_bytes"], compression=rc["compression"] or None,
                           split_bytes=rc["split_bytes"] or None, split_seconds=rc["split_seconds"] or None,
                           flush_seconds=rc["flush_seconds"],
                           metadata=build_metadata(configs, calibration_text(rc["calibration"])))
    except (RecorderError, OSError) as e:
        svc.log.error("cannot record: %s", e)
        return 3
    svc.log.info("recording %s to %s (configs of: %s)", ", ".join(keys or rc["keys"]), path,
                 ", ".join(sorted(configs)) or "no service answered")
    failed = {"error": None}

    def on_sample(payload: bytes, meta) -> None:
        if failed["error"]:
            return
        try:
            rec.record(meta.key, payload, int(meta.recv_time * 1e9))
        except RecorderError as e:  # full disk, I/O error: stop, keep what was written
            failed["error"] = str(e)
            svc.set_state("failed", str(e))
            svc.log.error("%s", e)
            svc.stop()

    def poll(_now):
        if not failed["error"]:
            try:
                rec.poll()
            except RecorderError as e:
                failed["error"] = str(e)
                svc.stop()

    def finish():
        try:
            summary = rec.close()
            print(format_summary(summary), flush=True)
        except RecorderError as e:
            svc.log.error("closing the recording: %s", e)

    for k in keys or rc["keys"]:
        svc.subscribe(k, on_sample, raw=True)
    svc.every(0.25, poll)
    svc.status_extra = lambda: {"path": str(rec.path), "error": failed["error"], **_short(rec.summary())}
    svc.on_stop(finish)
    svc.set_state("recording", str(path))
    svc.run()
    return 4 if failed["error"] else 0


def _short(summary: dict) -> dict:
    keys = summary.get("keys", {})
    return {"keys": {k: {f: v.get(f) for f in ("count", "lost", "gaps", "restarts") if f in v}
                     for k, v in keys.items()}} if isinstance(keys, dict) else {}
