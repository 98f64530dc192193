"""The service shell alone, in one process: a driver thread publishes raw samples on the
service's own session at ``rate`` Hz; the service's raw subscriber echoes each one with
``Publisher.put_bytes``. CPU (all threads, time.process_time) per sample = the shell's
per-message cost (Zenoh callback thread hop, queue, loop, dispatch, publish) without a
stage, a decode or a network. Run it with PYTHONPATH at the tree to measure.

    .venv/bin/python bench/service_shell_micro.py [n] [rate_hz]
"""
from __future__ import annotations

import os
import sys
import threading
import time

from robovie.bus.session import free_port_base


def main(n: int = 4000, rate: float = 1000.0) -> None:
    os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(free_port_base())
    import zenoh
    from robovie.bus.service import Service
    svc = Service("bench", None, "shell micro-benchmark")
    svc.configure(["--log-level", "warning"])
    out = svc.publisher("robovie/bench/out")
    got = [0]

    def on_raw(payload, meta):
        got[0] += 1
        out.put_bytes(payload)

    svc.subscribe("robovie/bench/in", on_raw, raw=True)
    drv = svc.session.declare_publisher("robovie/bench/in")
    res = {}

    def driver():
        time.sleep(1.0)
        payload = os.urandom(160)
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(n):
            drv.put(payload, timestamp=svc.session.new_timestamp())
            nxt = t0 + (i + 1) / rate
            d = nxt - time.perf_counter()
            if d > 0:
                time.sleep(d)
        time.sleep(0.2)
        res["cpu"], res["wall"] = time.process_time() - c0, time.perf_counter() - t0
        svc.stop()

    threading.Thread(target=driver, daemon=True).start()
    svc.run()
    print(f"{got[0]}/{n} samples echoed at {rate:.0f} Hz: {res['cpu'] / n * 1e6:.1f} µs CPU per sample "
          f"(process, all threads), {100 * res['cpu'] / res['wall']:.1f} % core; load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 4000, float(sys.argv[2]) if len(sys.argv) > 2 else 1000.0)
