"""Lose nothing, and say so: per-key sequence accounting (pure, no I/O).

Every bus message carries ``seq`` (+1 per put, per publisher). :class:`SeqTracker` sees
each received ``(key, seq, log_time)`` and counts, per key:

* ``gaps`` / ``lost``: a jump forward ``seq > last + 1`` loses ``seq - last - 1`` samples;
* ``restarts``: ``seq < last`` means the publisher restarted (a new run, counting from 0),
  not a gap of minus N. Samples before the new run's first seen seq are counted as lost
  (``lost_at_restart``), because the recorder was listening while they were published;
  the first run's leading seqs are not (the recorder may simply have started later);
* ``duplicates``: ``seq == last``;
* ``invalid``: payloads that failed to decode (no usable seq);
* first/last receive time, rate.
"""
from __future__ import annotations

from dataclasses import dataclass, field

MAX_GAPS_LISTED = 50  # per key; all gaps are counted, only the first ones are listed


@dataclass
class KeyStats:
    count: int = 0
    invalid: int = 0
    first_ns: int | None = None
    last_ns: int | None = None
    first_seq: int | None = None
    last_seq: int | None = None
    gaps: int = 0
    lost: int = 0
    lost_at_restart: int = 0
    restarts: int = 0
    duplicates: int = 0
    gap_list: list = field(default_factory=list)  # [after_seq, next_seq, log_time_s]
    valid_first_ns: int | None = None  # valid samples only, for the rate
    valid_last_ns: int | None = None

    def _time(self, log_time_ns: int) -> None:
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        if self.last_ns is None or log_time_ns > self.last_ns:
            self.last_ns = log_time_ns


class SeqTracker:
    def __init__(self) -> None:
        self._keys: dict[str, KeyStats] = {}

    def _stats(self, key: str) -> KeyStats:
        s = self._keys.get(key)
        if s is None:
            s = self._keys[key] = KeyStats()
        return s

    def observe(self, key: str, seq: int, log_time_ns: int) -> None:
        if isinstance(seq, bool) or not isinstance(seq, int) or seq < 0:
            raise ValueError(f"{key}: seq must be a non-negative int, got {seq!r}")
        s = self._stats(key)
        s.count += 1
        s._time(log_time_ns)
        if s.valid_first_ns is None or log_time_ns < s.valid_first_ns:
            s.valid_first_ns = log_time_ns
        if s.valid_last_ns is None or log_time_ns > s.valid_last_ns:
            s.valid_last_ns = log_time_ns
        last = s.last_seq
        if last is None:
            s.first_seq = seq
        elif seq == last + 1:
            pass
        elif seq > last + 1:
            s.gaps += 1
            s.lost += seq - last - 1
            if len(s.gap_list) < MAX_GAPS_LISTED:
                s.gap_list.append([last, seq, log_time_ns / 1e9])
        elif seq == last:
            s.duplicates += 1
        else:  # seq < last: a restarted publisher
            s.restarts += 1
            s.lost_at_restart += seq
            s.lost += seq
        s.last_seq = seq

    def observe_invalid(self, key: str, log_time_ns: int) -> None:
        s = self._stats(key)
        s.invalid += 1
        s._time(log_time_ns)

    @property
    def keys(self) -> list[str]:
        return sorted(self._keys)

    def summary(self) -> dict:
        """A JSON-able summary: totals and one entry per key."""
        keys = {}
        for k in self.keys:
            s = self._keys[k]
            span = ((s.last_ns - s.first_ns) / 1e9) if s.first_ns is not None else 0.0
            vspan = ((s.valid_last_ns - s.valid_first_ns) / 1e9
                     if s.valid_first_ns is not None else 0.0)
            rate = (s.count - 1) / vspan if vspan > 0 and s.count > 1 else 0.0
            keys[k] = dict(count=s.count, invalid=s.invalid, gaps=s.gaps, lost=s.lost,
                           lost_at_restart=s.lost_at_restart, restarts=s.restarts,
                           duplicates=s.duplicates, first_seq=s.first_seq,
                           last_seq=s.last_seq,
                           first_s=None if s.first_ns is None else s.first_ns / 1e9,
                           last_s=None if s.last_ns is None else s.last_ns / 1e9,
                           duration_s=span, rate_hz=rate, gap_list=list(s.gap_list))
        firsts = [v["first_s"] for v in keys.values() if v["first_s"] is not None]
        lasts = [v["last_s"] for v in keys.values() if v["last_s"] is not None]
        return dict(
            keys=keys,
            messages=sum(v["count"] for v in keys.values()),
            invalid=sum(v["invalid"] for v in keys.values()),
            lost=sum(v["lost"] for v in keys.values()),
            gaps=sum(v["gaps"] for v in keys.values()),
            restarts=sum(v["restarts"] for v in keys.values()),
            duration_s=(max(lasts) - min(firsts)) if firsts else 0.0,
        )


def format_summary(summary: dict) -> str:
    """A human-readable table of :meth:`SeqTracker.summary` (also of ``rec_info``)."""
    lines = [f"{'key':<28} {'count':>8} {'rate Hz':>8} {'lost':>6} {'gaps':>5} "
             f"{'restarts':>8} {'dup':>4} {'invalid':>7}"]
    for k, v in summary["keys"].items():
        lines.append(f"{k:<28} {v['count']:>8} {v['rate_hz']:>8.1f} {v['lost']:>6} "
                     f"{v['gaps']:>5} {v['restarts']:>8} {v['duplicates']:>4} "
                     f"{v['invalid']:>7}")
    verdict = ("nothing lost" if summary["lost"] == 0 and summary["invalid"] == 0
               else f"LOST {summary['lost']} sample(s) in {summary['gaps']} gap(s)"
                    f"{'' if not summary['restarts'] else ' (incl. restarts)'}, "
                    f"{summary['invalid']} invalid payload(s) kept raw")
    lines.append(f"total {summary['messages']} messages over {summary['duration_s']:.2f} s; "
                 f"{verdict}")
    return "\n".join(lines)
