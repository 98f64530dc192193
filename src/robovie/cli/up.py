"""`robovie up`: start the pipeline as separate processes, watch them, restart the ones
that crash (with back-off), stop them all on Ctrl-C.

Swapping a stage is the lab's daily workflow: ``--without fusion`` runs the rest with the
fusion stage taken out; ``--replace fusion="python my_fusion.py"`` runs the user's program
in its place (it gets ``ROBOVIE_ZENOH_PORT_BASE`` and ``ROBOVIE_ZENOH_ENDPOINTS`` in its
environment, so a Zenoh program of any language can join the bus).
"""
from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from typing import Callable
from pathlib import Path

from robovie import bus
from robovie.config import common_defaults

REPO_ROOT = Path(__file__).resolve().parents[3]


def _services_dir() -> Path:
    """``$ROBOVIE_SERVICES_DIR``, else the repository's services/ (a checkout, an editable
    install), else the copy a non-editable install carries (pyproject's data-files, under
    ``<prefix>/share/robovie-stab/services``: the Docker image)."""
    env = os.environ.get("ROBOVIE_SERVICES_DIR")
    if env:
        return Path(env)
    repo = REPO_ROOT / "services"
    return repo if repo.is_dir() else Path(sys.prefix) / "share" / "robovie-stab" / "services"


SERVICES_DIR = _services_dir()
PIPELINE = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder")


def service_command(name: str) -> list[str]:
    main = SERVICES_DIR / name / "main.py"
    if not main.exists():
        raise FileNotFoundError(f"service {name!r}: {main} not found (set ROBOVIE_SERVICES_DIR)")
    return [sys.executable, str(main)]


@dataclass
class Child:
    name: str
    argv: list[str]
    env: dict
    shell_note: str = ""
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    restarts: int = 0
    quick_crashes: int = 0
    next_start: float = 0.0
    last_exit: int | None = None
    log: list = field(default_factory=list)
    ready: Callable[[], bool] | None = None   # start_all waits for it (the secure router's port)

    def start(self, now: float) -> None:
        from robovie.bus.service import LAUNCHER_PID_ENV
        # our services follow this process: if it dies, they stop (bus.service.follow_launcher).
        # A --replace'd program is the user's: it may run ours under a shell, whose parent we are not
        env = {k: v for k, v in (os.environ if self.env is None else self.env).items() if k != LAUNCHER_PID_ENV}
        if not self.shell_note:
            env[LAUNCHER_PID_ENV] = str(os.getpid())
        self.proc = subprocess.Popen(self.argv, env=env, start_new_session=True)
        self.started_at = now

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None


class Launcher:
    """Process supervision, independent of Zenoh (the health display uses the bus)."""

    def __init__(self, children: list[Child], backoff_s: float = 0.5, backoff_max_s: float = 10.0,
                 healthy_after_s: float = 10.0, out=sys.stderr):
        self.children = children
        self.backoff_s, self.backoff_max_s, self.healthy_after_s = backoff_s, backoff_max_s, healthy_after_s
        self.out = out
        self._stopping = False
        self._stopped = False

    def say(self, text: str) -> None:
        print(f"[robovie up] {text}", file=self.out, flush=True)

    def start_all(self, names=None) -> None:
        now = time.monotonic()
        for c in self.children:
            if names is not None and c.name not in names:
                continue
            c.start(now)
            self.say(f"started {c.name} (pid {c.pid}){c.shell_note}")
            if c.ready is not None:
                deadline = time.monotonic() + 10.0
                while not c.ready() and time.monotonic() < deadline and c.proc.poll() is None:
                    time.sleep(0.05)

    def poll(self) -> None:
        """Restart children that exited, with exponential back-off on repeated crashes."""
        now = time.monotonic()
        for c in self.children:
            if c.proc is None and c.started_at == 0.0:
                continue                  # not started yet (the robot waits for the pipeline)
            if c.proc is None:
                if now >= c.next_start:
                    c.start(now)
                    c.restarts += 1
                    self.say(f"restarted {c.name} (pid {c.pid}, restart #{c.restarts})")
                continue
            rc = c.proc.poll()
            if rc is None:
                if now - c.started_at > self.healthy_after_s:
                    c.quick_crashes = 0
                continue
            if self._stopping:
                continue
            c.last_exit = rc
            c.quick_crashes += 1
            delay = min(self.backoff_max_s, self.backoff_s * 2 ** (c.quick_crashes - 1))
            c.next_start = now + delay
            c.proc = None
            self.say(f"{c.name} exited with code {rc}; restarting in {delay:.1f} s")

    # The robot (or its simulator) and the router go last: the bridge writes every offset
    # back to zero on exit, which needs the board and the bus still there.
    INFRASTRUCTURE = ("sim", "router")
    STACKS_WAIT_S = 0.3   # for a stuck child's stack dump (SIGUSR1) to be written before the SIGKILL

    def stop_all(self, grace_s: float = 3.0) -> None:
        """Stop every child (the pipeline, then the infrastructure); once: a second call returns."""
        if self._stopped:
            return
        self._stopping = True
        first = [c for c in self.children if c.name not in self.INFRASTRUCTURE]
        last = [c for c in self.children if c.name in self.INFRASTRUCTURE]
        for group in (first, last):
            for c in group:
                if c.proc and c.proc.poll() is None:
                    c.proc.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + grace_s
            for c in group:
                if c.proc is None:
                    continue
                try:
                    c.proc.wait(timeout=max(0.05, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    self.say(f"{c.name} did not stop in {grace_s} s; where it waits (its stacks on SIGUSR1), "
                             "then killing it")
                    # a service prints every thread's stack on SIGUSR1 (robovie.bus.service): the
                    # next time a bridge has to be killed (its offsets left on the board), the log says why
                    try:
                        c.proc.send_signal(signal.SIGUSR1)
                        c.proc.wait(timeout=self.STACKS_WAIT_S)
                    except (subprocess.TimeoutExpired, ProcessLookupError):
                        pass
                    try:
                        os.killpg(c.proc.pid, signal.SIGKILL)   # its whole group, as before
                    except ProcessLookupError:
                        pass
                    c.proc.wait()
        self._stopped = True
        self.say("all stopped")


def supervise(session, launcher: "Launcher", children: list[Child], robot_side: list[str], args, stop: dict) -> None:
    """Start the robot once every service is alive, then restart what crashes and print the
    health every ``--status-every`` s, until ``stop["flag"]`` or ``--duration``."""
    from robovie.bus.tools import alive_services, query_json
    t0 = time.monotonic()
    next_health = t0 + max(args.status_every, 1.0)
    if robot_side:
        wanted = {c.name for c in children if c.name in PIPELINE and c.shell_note == ""}
        deadline = time.monotonic() + args.start_timeout
        while not stop["flag"] and time.monotonic() < deadline:
            if wanted <= set(alive_services(session, 0.5)):
                break
            launcher.poll()
            time.sleep(0.1)
        else:
            if not stop["flag"]:
                launcher.say(f"not every service came up in {args.start_timeout:g} s; starting the robot anyway")
        launcher.start_all(robot_side)
    while not stop["flag"]:
        launcher.poll()
        now = time.monotonic()
        if args.duration and now - t0 >= args.duration:
            break
        if args.status_every and now >= next_health:
            next_health = now + args.status_every
            alive = set(alive_services(session, 0.5))
            status = {d.get("service"): d for d in query_json(session, f"{bus.STATUS_PREFIX}/*", timeout_s=0.5)}
            parts = []
            for c in children:
                if c.name == "router":
                    parts.append(f"router: {'up' if c.proc and c.proc.poll() is None else 'DOWN'}")
                    continue
                st = status.get(c.name)
                if st is None and c.shell_note:
                    parts.append(f"{c.name}: {replaced_health(c, status, c.name in alive)}")
                elif st is None:
                    parts.append(f"{c.name}: {'alive' if c.name in alive else 'DOWN'}")
                else:
                    outs = ",".join(f"{k.split('robovie/')[-1]}@{v['rate_hz']:.0f}Hz"
                                    for k, v in st["outputs"].items())
                    parts.append(f"{c.name}: {st['state']}{' ' + outs if outs else ''}"
                                 f"{' drop=' + str(st['counters']['dropped']) if st['counters']['dropped'] else ''}"
                                 f"{shadow_note(st)}")
            launcher.say(" | ".join(parts))
        time.sleep(0.1)


def _port_base() -> int:
    from robovie.bus.session import port_base
    return port_base()


def records(args) -> bool:
    """`robovie up` records only when asked (``--record`` or ``--record-dir DIR``): a
    pipeline started to try something must not fill the disk where it was started."""
    return bool(getattr(args, "record", False) or getattr(args, "record_dir", None))


def launched_names(args) -> list[str]:
    """The processes `robovie up` will start, from its arguments alone (nothing loaded)."""
    names = ["router"] if getattr(args, "secure", False) else []
    if not args.robot:
        names += ["sim"] + (["vgyro-sim"] if args.vgyro_sim else [])
    replaced = {r.split("=", 1)[0] for r in args.replace or [] if "=" in r}
    names += [n for n in PIPELINE if n not in (args.without or [])
              and (n != "recorder" or records(args) or n in replaced)]
    return names


def refuse_busy_port_base(names: list[str], out=sys.stderr) -> None:
    """A second pipeline on a port base in use is refused before anything starts (exit 2,
    one line naming the port and the way to another base): its services could not listen,
    would crash-loop, and the running pipeline's would see them come and go. A bind test:
    the running pipeline sees nothing of it."""
    from robovie.bus.session import PORT_BASE_HINT, ports_in_use
    z = common_defaults()["zenoh"]
    if z.get("config_file") or os.environ.get("ZENOH_CONFIG"):
        return    # the user's own Zenoh config says where to listen
    base = _port_base()
    slots = [z["slots"][n] for n in names if n in z["slots"]]
    if "router" in names:
        slots.append(z["router_slot"])
    busy = ports_in_use(z["host"], sorted(base + s for s in set(slots)))
    if busy:
        print(f"robovie up: port base {base} is in use (tcp/{z['host']}:{busy[0]} taken{' and more' if len(busy) > 1 else ''}"
              f": another pipeline running?); {PORT_BASE_HINT}", file=out, flush=True)
        raise SystemExit(2)


def build_children(args) -> list[Child]:
    replaced = {}
    for r in args.replace or []:
        if "=" not in r:
            raise SystemExit(f"--replace wants NAME=COMMAND, got {r!r}")
        name, cmd = r.split("=", 1)
        if name not in PIPELINE:
            raise SystemExit(f"--replace: unknown service {name!r} (one of {', '.join(PIPELINE)})")
        replaced[name] = cmd
    without = set(args.without or [])
    m = getattr(args, "max_offset_deg", None)
    if m is not None and not (m > 0 and m < 180):   # NaN too
        raise SystemExit(f"--max-offset-deg wants a positive number of degrees, got {m}")
    for w in without:
        if w not in PIPELINE:
            raise SystemExit(f"--without: unknown service {w!r} (one of {', '.join(PIPELINE)})")
    sets = check_sets(args, replaced, without)
    z = common_defaults()["zenoh"]
    base = _port_base()
    env = dict(os.environ, ROBOVIE_ZENOH_PORT_BASE=str(base),
               ROBOVIE_ZENOH_ENDPOINTS=",".join(f"tcp/{z['host']}:{base + s}" for s in z["slots"].values()))
    common = []
    if args.log_level:
        common += ["--log-level", args.log_level]
    children: list[Child] = []
    if getattr(args, "secure", False):  # issue 9: every process a client of a local router
        env.update(_secure_env(args, z, base))
        router_port = base + z["router_slot"]
        children.append(Child("router", [sys.executable, "-m", "robovie.cli", "router"] + common, env,
                              ready=lambda: _port_open(z["host"], router_port)))
    sim = not args.robot
    if sim:
        sim_argv = [sys.executable, "-m", "robovie.cli", "sim", "--socket", args.sim_socket,
                    "--body", args.sim, "--scenario", args.scenario]
        for s in args.sim_set or []:
            sim_argv += ["--set", s]
        if args.walk:
            sim_argv += ["--walk", args.walk]
        children.append(Child("sim", sim_argv + common, env))
        if args.vgyro_sim:
            children.append(Child("vgyro-sim", [sys.executable, "-m", "robovie.cli", "vgyro-sim"] + common, env))
    for name in PIPELINE:
        if name in without or name == "recorder" and not records(args) and name not in replaced:
            continue
        if name in replaced:
            children.append(Child(name, shlex.split(replaced[name]), env,
                                  f" [replaced: {replaced[name]}]"))
            continue
        argv = service_command(name) + common
        cfg_file = Path(args.config_dir) / f"{name}.toml" if args.config_dir else None
        if cfg_file and cfg_file.exists():
            argv += ["--config", str(cfg_file)]
        if name == "usb-bridge" and sim:
            argv += ["--set", 'usb.backend="sim"', "--set", f'usb.sim_socket="{args.sim_socket}"']
        if name == "usb-bridge" and getattr(args, "shadow", False):
            argv += ["--set", "bridge.shadow=true"]
        if name == "usb-bridge" and getattr(args, "max_offset_deg", None) is not None:
            argv += ["--set", f"bridge.max_offset_deg={float(args.max_offset_deg)!r}"]
        if name in ("fusion", "slope-estimator", "corrector") and args.walk:
            argv += ["--set", f'walk.name="{args.walk}"']
        if name == "recorder" and args.record_dir:
            argv += ["--set", f'recorder.directory="{args.record_dir}"']
        for kv in sets[name]:
            argv += ["--set", kv]
        children.append(Child(name, argv, env))
    if getattr(args, "foxglove", False):   # issue 20: the live view beside the pipeline
        fox = [sys.executable, "-m", "robovie.cli", "foxglove", "--host", args.foxglove_host,
               "--port", str(args.foxglove_port)] + common
        if args.walk:
            fox += ["--walk", args.walk]
        children.append(Child("foxglove", fox, env, f" [ws://{args.foxglove_host}:{args.foxglove_port}]"))
    return children


def check_sets(args, replaced=(), without=()) -> dict[str, list[str]]:
    """Every ``--set SERVICE:section.key=value`` checked against its service's effective
    config (the one loader, :mod:`robovie.stages.config`) before anything starts: an
    unknown service or key, a wrong type or an out-of-range value is one line and exit 2."""
    from robovie.config import ConfigError, split_overrides
    from robovie.stages.config import service_config
    try:
        sets = split_overrides(args.service_set or [], PIPELINE)
        for name, kvs in sets.items():
            if kvs and name not in replaced and name not in without:
                service_config(name, kvs)
        if not args.robot:       # the simulated robot's scenario and keys, the same way
            from robovie.sim.factory import sim_config
            sim_config([f"sim.scenario={args.scenario!r}", f"sim.body={args.sim!r}", *(args.sim_set or [])])
    except ConfigError as e:
        print(f"robovie up: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    return sets


def _child_config_args(c: Child) -> tuple[str | None, list[str]]:
    """The ``--config FILE`` and ``--set`` texts of a robovie service's command line."""
    file, sets, argv = None, [], c.argv
    for i, a in enumerate(argv[:-1]):
        if a == "--config":
            file = argv[i + 1]
        elif a == "--set":
            sets.append(argv[i + 1])
    return file, sets


def child_configs(children: list[Child]) -> dict[str, dict]:
    """Each launched robovie service's effective config, exactly as it will load it (its
    --config-dir file, the launcher's own --set and the user's), by the one loader: what
    cannot load is refused here, before anything starts, not in a restart loop."""
    from robovie.config import ConfigError
    from robovie.stages.config import SERVICES, service_config
    out = {}
    for c in children:
        if c.name not in SERVICES or c.shell_note:     # a --replace'd program has its own config
            continue
        file, sets = _child_config_args(c)
        try:
            out[c.name] = service_config(c.name, sets, file)
        except ConfigError as e:
            print(f"robovie up: {c.name}: {e}", file=sys.stderr)
            raise SystemExit(2) from None
    return out


def _flat(d: dict, prefix: str = ""):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _flat(v, f"{prefix}{k}.")
        else:
            yield f"{prefix}{k}", v


def print_config(children: list[Child], args, out=sys.stdout) -> int:
    """`robovie up --print-config`: every service's effective config as
    ``service:section.key = value`` lines (the spelling ``--set`` takes), with the
    fusion keys the configured mode does not read marked ``# ignored: ...``."""
    import json
    from robovie.fusion.settings import ignored_keys
    for name, cfg in child_configs(children).items():
        ignored = {}
        if name == "fusion":
            ignored = {f"filter.{k}": why for k, why in ignored_keys(cfg["filter"]["mode"]).items()}
        print(f"# {name}", file=out)
        for key, v in _flat(cfg):
            note = f"    # ignored: {ignored[key]} (filter.mode = {cfg['filter']['mode']!r})" if key in ignored else ""
            print(f"{name}:{key} = {json.dumps(v)}{note}", file=out)
    for c in children:
        if c.shell_note:
            print(f"# {c.name}:{c.shell_note}", file=out)
    return 0


# what each pipeline service publishes: the health of a --replace'd program that answers no
# status query is read off its consumers' inputs (the bus contract names the keys)
OUTPUTS = {"usb-bridge": (bus.IMU_RAW,), "fusion": (bus.ORIENT,), "slope-estimator": (bus.SLOPE,),
           "corrector": (bus.OFFSETS,)}


def replaced_health(c: Child, status: dict, alive: bool) -> str:
    """A replaced service's real health: its process, and the rate at which the services
    downstream receive what it should publish (it need not speak the status protocol)."""
    if c.proc is None or c.proc.poll() is not None:
        return "DOWN (replaced)"
    rates = []
    for key in OUTPUTS.get(c.name, ()):
        seen = [st["inputs"][key]["rate_hz"] for st in status.values()
                if key in (st.get("inputs") or {}) and st["inputs"][key].get("rate_hz") is not None]
        if seen:
            rates.append(f"{key.split('robovie/')[-1]}@{max(seen):.0f}Hz")
    state = "alive" if alive else "running"
    return f"{state} (replaced, pid {c.pid}){' ' + ','.join(rates) if rates else ''}"


def shadow_note(status: dict) -> str:
    """The bridge's shadow mode on the health line: a lab must see that nothing is written."""
    x = status.get("extra") or {}
    mode = x.get("offsets_mode")
    if mode is None or mode == "armed" and not x.get("max_offset_deg"):
        return ""
    note = {"shadow": " SHADOW (writes 0; `robovie bridge arm`)", "arming": f" ARMING {x.get('gain', 0):.0%}",
            "disarming": f" DISARMING {x.get('gain', 0):.0%}", "armed": " armed"}[mode]
    return note + (f" limit ±{x['max_offset_deg']:g}°" if x.get("max_offset_deg") else "")


def _secure_env(args, z: dict, base: int) -> dict:
    from robovie.bus.security import credentials_path, default_secrets_dir, dictionary_path
    sdir = Path(args.secrets_dir).expanduser() if args.secrets_dir else default_secrets_dir()
    if not dictionary_path(sdir).exists() or not credentials_path(sdir, "launcher").exists():
        raise SystemExit(f"--secure: no credentials in {sdir}; run `robovie secrets init` first")
    return {"ROBOVIE_ZENOH_SECURE": "1", "ROBOVIE_SECRETS_DIR": str(sdir),
            "ROBOVIE_ZENOH_ENDPOINTS": f"tcp/{z['host']}:{base + z['router_slot']}"}


def _port_open(host: str, port: int) -> bool:
    import socket
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def add_arguments(p) -> None:
    p.add_argument("--secure", action="store_true",
                   help="start a local `robovie router` (usrpwd + access control); every process is "
                        "its client with its own credentials (docs/security.md)")
    p.add_argument("--secrets-dir", help="credentials for --secure (default: ~/.config/robovie/secrets)")
    p.add_argument("--robot", action="store_true", help="use the real robot over USB (default: simulated)")
    p.add_argument("--shadow", action="store_true",
                   help="the whole pipeline runs, but the bridge writes zero offsets until `robovie bridge arm`")
    p.add_argument("--max-offset-deg", type=float, metavar="N",
                   help="first-run limit: the bridge clamps every offset to ±N deg (inside the joint limits)")
    p.add_argument("--sim", choices=("kinematic", "physics"), default="kinematic",
                   help="simulated body (default: kinematic)")
    p.add_argument("--scenario", default="flat", help="simulated ground: flat | KIND[:key=value,...], e.g. "
                        "incline_uphill:slope_deg=6 or fixed:pitch_deg=-10 (`robovie sim --list-scenarios`)")
    p.add_argument("--sim-set", action="append", metavar="KEY=VALUE", help="override a simulator config key, e.g. sim.stand_s=5")
    p.add_argument("--sim-socket", default=os.environ.get("ROBOVIE_SIM_SOCKET", "/tmp/robovie-sim.sock"),
                   help="Unix socket of the simulated board")
    p.add_argument("--vgyro-sim", action="store_true",
                   help="also run a simulated visual gyroscope (robovie/vgyro from the sim truth)")
    p.add_argument("--walk", help="the walk the robot plays (default: the board's); given to the sim and the stages")
    p.add_argument("--foxglove", action="store_true",
                   help="also serve the live bus to Foxglove / Lichtblick (`robovie foxglove`; README: Live view)")
    p.add_argument("--foxglove-host", default="127.0.0.1", help="address of the live view (default 127.0.0.1)")
    p.add_argument("--foxglove-port", type=int, default=8765, help="port of the live view (default 8765)")
    p.add_argument("--without", action="append", metavar="NAME", help="leave this service out (repeatable)")
    p.add_argument("--replace", action="append", metavar="NAME=COMMAND",
                   help="run COMMAND instead of service NAME (repeatable)")
    p.add_argument("--set", dest="service_set", action="append", metavar="SERVICE:KEY=VALUE",
                   help="override a service's config key, e.g. fusion:filter.tilt_beta_walking=0.2 "
                        "(`--print-config` marks the keys the configured fusion mode ignores)")
    p.add_argument("--config-dir", help="directory with <service>.toml files layered over the defaults")
    p.add_argument("--record", action="store_true",
                   help="also run the recorder service (writes its recorder.directory, default ./recordings)")
    p.add_argument("--record-dir", metavar="DIR", help="run the recorder service, writing into DIR")
    p.add_argument("--port-base", type=int, metavar="N",
                   help="the Zenoh peer ports' base (default: $ROBOVIE_ZENOH_PORT_BASE or 7450); "
                        "each process listens on N + its slot, so two pipelines need bases ≥ 16 apart")
    p.add_argument("--print-config", action="store_true",
                   help="print each service's effective config (after --config-dir and --set) and exit; "
                        "keys the configured fusion mode ignores are marked")
    p.add_argument("--status-every", type=float, default=5.0, help="seconds between health lines (0: never)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0: run until Ctrl-C)")
    p.add_argument("--start-timeout", type=float, default=30.0,
                   help="longest wait for the pipeline's services before the simulated robot starts (s)")
    p.add_argument("--log-level", choices=("debug", "info", "warning", "error"))


def run(args) -> int:
    from robovie.bus.session import tool_session
    if args.port_base is not None:
        if not 1024 <= args.port_base <= 65535 - 16:
            print(f"robovie up: --port-base wants a port in 1024…65519, got {args.port_base}", file=sys.stderr)
            return 2
        os.environ["ROBOVIE_ZENOH_PORT_BASE"] = str(args.port_base)
    if not args.print_config:
        # first, before any config is loaded: a second `up` is told at once, and costs the
        # running pipeline (sharing the CPU) next to nothing
        refuse_busy_port_base(launched_names(args))
    children = build_children(args)
    if args.print_config:
        return print_config(children, args)
    child_configs(children)          # what a service could not load is refused now, not in a restart loop
    if getattr(args, "secure", False):
        os.environ.update({k: children[0].env[k] for k in ("ROBOVIE_ZENOH_SECURE", "ROBOVIE_SECRETS_DIR")})
    launcher = Launcher(children)
    stop = {"flag": False}

    def on_signal(*_):
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGHUP, on_signal)        # the terminal closed: stop as on Ctrl-C
    # The robot comes last: the simulated board starts its erect stand (sim.stand_s) when it
    # starts, so every stage is up by then and initialises on the robot at rest, as on the
    # real robot, where the walk is started once the PC is ready (§7.1.2).
    robot_side = [c.name for c in children if c.name in ("sim", "vgyro-sim")]
    launcher.start_all([c.name for c in children if c.name not in robot_side])
    try:
        with tool_session(identity="launcher" if getattr(args, "secure", False) else None) as session:
            try:
                supervise(session, launcher, children, robot_side, args, stop)
            finally:
                # the children before the session's close: a close that hangs must not leave them running
                launcher.stop_all()
    finally:
        launcher.stop_all()          # the session did not open: nothing was stopped yet
    return 0
