"""recorder: records the bus to MCAP (robovie/** by default), losing nothing and saying so.

A summary (counts, rates, gaps, lost samples per key) is printed at the end and stored in
the file. A full disk or an unwritable path stops recording with a clear error and keeps
what was written; a SIGKILL loses at most the last second.
"""
from robovie.bus.service import Service, exit_now
from robovie.stages.config import service_defaults
from robovie.stages.recorder import run_recorder


def main(argv=None) -> int:
    svc = Service("recorder", service_defaults("recorder"), __doc__)
    cfg = svc.configure(argv)
    return run_recorder(svc, cfg)


if __name__ == "__main__":
    exit_now(main())
