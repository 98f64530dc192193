"""The one stage event loop: the pipeline's stages in one process, on one clock.

Every pipeline stage (:class:`~robovie.stages.bridge.BridgeStage`,
:class:`~robovie.stages.fusion.FusionStage`, :class:`~robovie.stages.slope.SlopeStage`,
:class:`~robovie.stages.corrector.CorrectorStage`) speaks one small protocol, and the
live service shells (:meth:`robovie.bus.service.Service.serve`) and this loop drive it the
same way:

* ``name``, ``inputs`` (bus keys it subscribes to), ``outputs`` (keys it publishes),
  ``tick_hz`` (its own periodic task, or None);
* ``on(key, msg, now) -> [(key, msg), ...]``: a decoded message arrives at ``now``;
  raising :class:`robovie.bus.Dropped` refuses it (counted by reason). Before it does,
  the subscriber's :class:`robovie.bus.InputGate` has admitted it (time sanity against
  ``now``, the key's one publisher), here as in the services;
* ``tick(now) -> [(key, msg), ...]``; ``state() -> (state, detail) | None``;
  ``commands() -> {name: handler}``; ``status() -> dict``.

:class:`Pipeline` is the bus in process: a message published at ``t`` reaches each
subscriber ``bus_delay_s`` later (one hop, ``config/pipeline.toml``), events run in
(time, sequence) order, so a run is deterministic. Used by ``robovie replay-pipeline``
(raw samples injected at their recorded times), the in-process kinematic loop
(:mod:`robovie.stages.loop`) and the physics lockstep (:mod:`robovie.physics.lockstep`),
with the services' effective configs (:mod:`robovie.stages.config`).

``stalls`` (a :class:`StallPlan`): the machine pausing a stage's process, as a loaded CI
machine does (SIGSTOP for ~130 ms and more). A stalled stage does nothing in its windows;
what was delivered meanwhile reaches it when the window ends (its receive time then), and
its missed ticks run then as a live service's loop runs them (:meth:`robovie.bus.service.
Service.run`: the messages first, then the late ticks back to back, or one when more than
``runtime.max_catchup_ticks`` were missed). The board is never stalled here: its body
steps on the clock, as the live simulator's does (it catches up after its own pause).
"""
from __future__ import annotations

import heapq
import tomllib
from importlib import resources
from typing import Callable, Iterable

from robovie import bus
from robovie.stages.config import PIPELINE, pipeline_configs

T0_S = 1000.0   # in-process runs start here (bus times must be > 0)


def pipeline_defaults() -> dict:
    return tomllib.loads(resources.files("robovie").joinpath("config/pipeline.toml").read_text())["pipeline"]


class StallPlan:
    """Pauses of the stages ``stages`` (names; every stage when empty): one of ``pause_s``
    every ``every_s`` × U(0.7, 1.3) from ``start_s`` (absolute time), drawn from ``seed``, so
    the pauses land at every phase of the gait. ``windows``: explicit ``(start, end)`` pairs
    instead. Deterministic."""

    def __init__(self, stages: Iterable[str] = (), *, pause_s: float = 0.0, every_s: float = 1.0,
                 start_s: float = T0_S, end_s: float = T0_S + 3600.0, seed: int = 0, windows=None):
        import random
        self.stages = frozenset(stages)
        if windows is None:
            if not pause_s > 0 or not every_s > pause_s:
                raise ValueError(f"a stall plan needs 0 < pause_s < every_s (got {pause_s}, {every_s})")
            rng, windows, t = random.Random(seed), [], float(start_s)
            while True:
                t += every_s * rng.uniform(0.7, 1.3)
                if t >= end_s:
                    break
                windows.append((t, t + pause_s))
        # on the event queue's time grid (it rounds to 1 ns): an event deferred to a pause's end
        # is then past it
        self.windows = sorted((round(float(a), 9), round(float(b), 9)) for a, b in windows)
        self._starts = [a for a, _b in self.windows]

    def resume_at(self, stage: str, t: float) -> float | None:
        """The end of the pause stage ``stage`` is in at ``t``, or None."""
        if self.stages and stage not in self.stages:
            return None
        import bisect
        i = bisect.bisect_right(self._starts, t) - 1
        if i >= 0 and t < self.windows[i][1]:
            return self.windows[i][1]
        return None


class PipelineError(RuntimeError):
    """A stage failed (or, strict, produced a message the bus would refuse)."""


class FunctionStage:
    """A plain function ``fn(key, msg) -> [(key, msg)]`` as a stage (a lab's own stage in
    an offline run, tests)."""

    tick_hz = None

    def __init__(self, fn: Callable, inputs: Iterable[str], outputs: Iterable[str] = (), name: str | None = None):
        self.fn, self.inputs, self.outputs = fn, tuple(inputs), tuple(outputs)
        self.name = name or getattr(fn, "__name__", "stage")

    def on(self, key, msg, now):
        return self.fn(key, msg) or []


class Pipeline:
    """The stages on one simulated clock; see the module docstring.

    ``clock``: a :class:`robovie.sim.clock.ManualClock` the loop sets to ``t − t0_s`` as
    events run (the simulated board reads the same clock). ``encode``: validate every
    message as a live publisher does (a message the bus refuses is not delivered, counted
    in ``refused``, or with ``strict`` raises). ``bus_cfg``: the ``[bus]`` section each
    stage's input gate uses (one dict for all, or ``{stage name: dict}``; default the
    shipped one); the gates' ``now`` is this loop's clock, never wall time."""

    def __init__(self, stages: Iterable, *, bus_delay_s: float | None = None, t0_s: float = T0_S,
                 clock=None, encode: bool = True, strict: bool = False, manual: Iterable[str] = (),
                 bus_cfg: dict | None = None, hop: Callable[[float, str, str], float] | None = None,
                 stalls: StallPlan | None = None):
        from robovie.config import common_defaults
        from robovie.sim.clock import ManualClock
        self.stages = list(stages)
        per = bus_cfg if bus_cfg and all(isinstance(v, dict) and "future_s" in v for v in bus_cfg.values()) \
            else None
        default = (bus_cfg if bus_cfg and per is None else None) or common_defaults()["bus"]
        self.gates = {s.name: bus.InputGate((per or {}).get(s.name, default), s.name) for s in self.stages}
        self.notices: list[tuple[str, str, str]] = []      # (stage, level, text): the gates' news
        self.by_name = {s.name: s for s in self.stages}
        self.bus_delay_s = float(pipeline_defaults()["bus_delay_s"] if bus_delay_s is None else bus_delay_s)
        # hop(t, subscriber, key) -> delivery time, instead of t + bus_delay_s: a jittered bus
        # (robovie.physics.randomisation.BusJitter, the randomised robot's)
        self.hop = hop
        self.stalls = stalls
        self.max_catchup_ticks = int(common_defaults()["runtime"]["max_catchup_ticks"])
        self.stalled: dict[str, int] = {}        # events a stall deferred, per stage
        self.t0_s = float(t0_s)
        self.clock = clock or ManualClock()
        self.encode, self.strict = encode, strict
        self.subscribers: dict[str, list] = {}
        for s in self.stages:
            for key in s.inputs:
                self.subscribers.setdefault(key, []).append(s)
        # observers of every publication: tap(t, key, msg, payload bytes or None); the payload is
        # packed only while there is a tap. observers: obs(t, key, msg), before the taps, no payload
        self.taps: list[Callable] = []
        self.observers: list[Callable] = []
        self.rewrite: dict[str, Callable[[dict], dict]] = {}        # diagnosis: replace a key's messages
        self.seq: dict[str, int] = {}
        self._pub_names: dict[str, str] = {}     # source → bus.publisher_name(source), made once per stage
        self._targets: dict[tuple, tuple] = {}   # (key, source) → the stages it is delivered to
        self.refused: dict[str, dict] = {}
        self.dropped: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self._heap: list = []
        self._n = 0
        self._ticks: list = []
        manual = set(manual)       # stages whose tick the caller drives (step_stage): a USB stall test
        for s in self.stages:
            if getattr(s, "tick_hz", None) and s.name not in manual:
                self.every(1.0 / s.tick_hz, s, first_s=self.t0_s + 1.0 / s.tick_hz)

    # -- time ----------------------------------------------------------------------------
    def now(self) -> float:
        return self.t0_s + self.clock.now_s()

    def _push(self, t: float, kind: str, a=None, b=None, c=None) -> None:
        heapq.heappush(self._heap, (round(t, 9), self._n, kind, a, b, c))
        self._n += 1

    def every(self, period_s: float, what, first_s: float | None = None) -> None:
        """A stage's tick, or ``what(now)`` (an observer: truth, a monitor) every ``period_s``."""
        self._push(self.now() + period_s if first_s is None else first_s, "tick", what, float(period_s))

    # -- the bus -------------------------------------------------------------------------
    def publish(self, t: float, key: str, msg: dict, source: str = "", cause: dict | None = None) -> bool:
        """Publish ``msg`` on ``key`` at ``t``: ``seq`` and a missing ``t`` are added (the
        cause's time for a reaction to a message, else ``t``), validated, seen by the taps
        at ``t`` and delivered to every subscriber ``bus_delay_s`` later."""
        msg = dict(msg)
        msg.setdefault("t", t if cause is None else cause.get("t", t))
        if key in self.rewrite:
            msg = self.rewrite[key](msg)
        msg["seq"] = self.seq.get(key, 0)
        # each stage is its own publisher, as each service is live (one id per stage)
        pub = self._pub_names.get(source)
        if pub is None:
            pub = self._pub_names[source] = bus.publisher_name(source or "pipeline")
        msg["pub"], msg["pub_id"] = pub, bus.derived_id(pub)
        payload = None
        if self.encode:
            try:
                if self.taps:
                    payload = bus.encode(key, msg)
                else:                  # no one reads the bytes: the same checks, nothing packed
                    bus.check_publication(key, msg)
            except bus.EncodeError as e:
                why = (f"on seq={cause.get('seq')} t={cause.get('t')}" if cause is not None
                       else f"at t={t}") + f": {e}"
                if self.strict:
                    raise PipelineError(f"stage {source or '?'} published an invalid {key} {why}") from e
                r = self.refused.setdefault(f"{source} {key}", {"count": 0, "first": ""})
                if not r["count"]:
                    r["first"] = why
                r["count"] += 1
                return False
        self.seq[key] = msg["seq"] + 1
        self.published[key] = self.published.get(key, 0) + 1
        for obs in self.observers:
            obs(t, key, msg)
        for tap in self.taps:
            tap(t, key, msg, payload)
        targets = self._targets.get((key, source))
        if targets is None:       # the key's subscribers but the publisher itself, in order, made once
            targets = self._targets[(key, source)] = tuple(
                s for s in self.subscribers.get(key, ()) if s.name != source)
        if targets:
            hop, heap, push = self.hop, self._heap, heapq.heappush
            if hop is None:       # one hop for all: the same delivery time, rounded once
                td = round(t + self.bus_delay_s, 9)
                for s in targets:     # as _push: on the 1 ns grid, in publication order
                    push(heap, (td, self._n, "deliver", s, key, msg))
                    self._n += 1
            else:
                for s in targets:
                    push(heap, (round(hop(t, s.name, key), 9), self._n, "deliver", s, key, msg))
                    self._n += 1
        return True

    def inject(self, key: str, msg: dict, t: float | None = None) -> None:
        """An outside source's message (a recording's raw sample) delivered to the
        subscribers ``bus_delay_s`` after ``t`` (default now), as published; not re-encoded."""
        t = self.now() if t is None else t
        for s in self.subscribers.get(key, ()):
            self._push(t + self.bus_delay_s, "deliver", s, key, msg)

    def _emit(self, t: float, stage, outs, cause: dict | None = None) -> None:
        for key, msg in outs or ():
            self.publish(t, key, msg, stage.name, cause)

    # -- the loop ------------------------------------------------------------------------
    def run_until(self, t_end: float) -> None:
        """Run every event up to ``t_end`` (absolute time), then hold the clock there."""
        heap, pop, gates, clock, publish = self._heap, heapq.heappop, self.gates, self.clock, self.publish
        t0, now_s, stalls = self.t0_s, clock.now_s, self.stalls
        t_last = t_end + 1e-12
        while heap and heap[0][0] <= t_last:
            t, _n, kind, a, b, c = pop(heap)
            if t - t0 > now_s():
                clock.set(t - t0)
            if stalls is not None and self._stalled(t, kind, a, b, c):
                continue
            if kind == "deliver":
                stage, key, msg = a, b, c
                gate = gates[stage.name]
                try:
                    gate.admit(key, msg, t)        # the same admission as a live service's
                    outs = stage.on(key, msg, t)
                except bus.Dropped as e:
                    self.dropped[f"{stage.name} {e.reason}"] = self.dropped.get(f"{stage.name} {e.reason}", 0) + 1
                    continue
                except Exception as e:
                    raise PipelineError(f"stage {stage.name} failed on {key} seq={msg.get('seq')} "
                                        f"t={msg.get('t')}: {e!r}") from e
                finally:
                    if gate.notices:
                        self.notices += [(stage.name, lvl, txt) for lvl, txt in gate.take_notices()]
                if outs:                           # as _emit
                    for okey, omsg in outs:
                        publish(t, okey, omsg, stage.name, msg)
            else:
                what, period = a, b
                # c: the time a stall made this tick late from (None: on time). As a live service's
                # loop: the next is one period after the one due, unless that is too far behind
                nxt = (t if c is None else c) + period
                if c is not None and t - nxt > self.max_catchup_ticks * period:
                    nxt = t + period
                self._push(nxt, "tick", what, period)
                if callable(what):
                    if what(t) is StopIteration:
                        self._heap.clear()
                        self.stopped_at = t
                        return
                else:
                    try:
                        outs = what.tick(t)
                    except Exception as e:
                        raise PipelineError(f"stage {what.name} failed in its tick at t={t}: {e!r}") from e
                    self._emit(t, what, outs)
        if t_end - self.t0_s > self.clock.now_s():
            self.clock.set(t_end - self.t0_s)

    def _stalled(self, t, kind, a, b, c) -> bool:
        """Defer an event of a stage in a pause to the pause's end (ticks just after the
        messages, as a live loop drains its queue first); True if deferred."""
        stage = a if kind == "deliver" else None if callable(a) else a
        if stage is None:
            return False
        end = self.stalls.resume_at(stage.name, t)
        if end is None:
            return False
        self.stalled[stage.name] = self.stalled.get(stage.name, 0) + 1
        if kind == "deliver":
            self._push(end, kind, a, b, c)
        else:
            self._push(end + 1e-6, kind, a, b, t if c is None else c)
        return True

    def step_stage(self, name: str, t: float) -> None:
        """Run up to ``t``, then one tick of stage ``name`` at ``t`` (a caller-driven clock)."""
        self.run_until(t)
        stage = self.by_name[name]
        self._emit(t, stage, stage.tick(t))

    def run_for(self, seconds: float) -> None:
        self.run_until(self.now() + seconds)

    def status(self) -> dict:
        return {s.name: s.status() for s in self.stages if hasattr(s, "status")}


# -- building the pipeline's stages ---------------------------------------------------------

def make_stages(configs: dict[str, dict], *, model=None, backend=None, clock=None,
                services: Iterable[str] = PIPELINE) -> list:
    """The stages of ``services`` from their effective configs (:func:`pipeline_configs`),
    sharing one robot model and walk. ``backend``/``clock``: the bridge's pyusb backend
    (the simulated board in process) and its time source."""
    from robovie.robot_model import load_robot_model
    model = model or load_robot_model()
    out, walk = [], None
    for name in services:
        cfg = configs[name]
        if name == "usb-bridge":
            from robovie.stages.bridge import BridgeStage
            out.append(BridgeStage(cfg, model=model, backend=backend, clock=clock))
        elif name == "fusion":
            from robovie.stages.fusion import FusionStage
            out.append(FusionStage(cfg))
        elif name == "slope-estimator":
            from robovie.stages.slope import SlopeStage
            st = SlopeStage(cfg, model=model, walk=walk)
            walk = walk or st.walk
            out.append(st)
        elif name == "corrector":
            from robovie.stages.corrector import CorrectorStage
            st = CorrectorStage(cfg, model=model, walk=walk)
            walk = walk or st.walk
            out.append(st)
        else:
            raise ValueError(f"not a pipeline stage: {name!r}")
    return out


OFFLINE = ("fusion", "slope-estimator", "corrector")


def offline_pipeline(overrides: Iterable[str] = (), walk: str = "default", **kw) -> Pipeline:
    """fusion → slope-estimator → corrector, no bridge: ``robovie replay-pipeline``'s."""
    configs = pipeline_configs(overrides, services=OFFLINE, walk=walk)
    return Pipeline(make_stages(configs, services=OFFLINE), bus_cfg={n: c["bus"] for n, c in configs.items()}, **kw)
