"""Layered TOML configuration: shipped defaults, then a file, then ``--set`` overrides.

The defaults file *is* the schema: a key that is not in the defaults is refused, and a
value must have the default's type (an int is accepted where a float is expected). A
service may add range checks with ``validate(cfg)`` raising :class:`ConfigError`.
Errors name the offending key, so a typo fails at start, not an hour into a run.
"""
from __future__ import annotations

import copy
import functools
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterable


class ConfigError(ValueError):
    def __init__(self, key: str, message: str):
        super().__init__(f"config key '{key}': {message}")
        self.key = key


@functools.lru_cache(maxsize=64)
def _parsed(text: str) -> dict:
    return tomllib.loads(text)


def _loads(text: str) -> dict:
    """``tomllib.loads(text)``, parsed once per distinct text (building the in-process
    pipeline read the same few files ~70 times); every caller gets its own copy."""
    return copy_data(_parsed(text))


def loads_toml(text: str) -> dict:
    """``tomllib.loads(text)`` for a file read more than once per process (the robot model, a
    walk: each sim-run builds them twice): parsed once per distinct text, a copy each call;
    tomllib's TOMLDecodeError as before."""
    return _loads(text)


_ATOMIC = frozenset({str, int, float, bool, type(None)})


def copy_data(x):
    """A deep copy of configuration data: parsed TOML and what is built from it (dicts,
    lists, strings, numbers, booleans), each dict and list a new one in the same order, as
    ``copy.deepcopy`` makes it, ~4x faster (the corrector service's defaults: 390 -> 88 us;
    building a sim-run's stages made 15 000 deepcopy calls; issue 18 step 8). Anything else (a tuple, a date, an array, a dict
    subclass) is handed to ``copy.deepcopy``. The data has no shared or cyclic parts (a
    parse's tables never do), which deepcopy would keep shared."""
    t = type(x)
    if t is dict:
        return {k: copy_data(v) for k, v in x.items()}
    if t is list:
        return [copy_data(v) for v in x]
    if t in _ATOMIC:
        return x
    return copy.deepcopy(x)


def common_defaults() -> dict:
    """Keys every process has (Zenoh session, logging)."""
    text = resources.files("robovie").joinpath("config/common.toml").read_text()
    return _loads(text)


def load_toml(path: str | Path) -> dict:
    p = Path(path)
    try:
        with p.open("rb") as f:
            return _loads(f.read().decode())      # as tomllib.load: the file's bytes as UTF-8
    except FileNotFoundError:
        raise ConfigError(str(p), "file not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(p), f"not valid TOML: {e}") from None


def _type_name(v: Any) -> str:
    return {bool: "bool", int: "int", float: "float", str: "str", list: "list",
            dict: "table"}.get(type(v), type(v).__name__)


def _coerce(key: str, default: Any, value: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(key, f"expected a bool, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"expected a number, got {_type_name(value)} {value!r}")
        return float(value)
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(key, f"expected an int, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(key, f"expected a string, got {_type_name(value)} {value!r}")
        return value
    if isinstance(default, list):
        if not isinstance(value, list):
            raise ConfigError(key, f"expected a list, got {_type_name(value)} {value!r}")
        if default:
            return [_coerce(f"{key}[{i}]", default[0], x) for i, x in enumerate(value)]
        return value
    raise ConfigError(key, f"unsupported default type {_type_name(default)}")


def merge(base: dict, layer: dict, prefix: str = "") -> dict:
    """``base`` updated by ``layer``; unknown keys and wrong types raise ConfigError."""
    out = copy_data(base)
    for k, v in layer.items():
        key = f"{prefix}{k}"
        if k not in out:
            raise ConfigError(key, "unknown key (not in the shipped defaults)")
        if isinstance(out[k], dict):
            if not isinstance(v, dict):
                raise ConfigError(key, f"expected a table, got {_type_name(v)}")
            out[k] = merge(out[k], v, key + ".")
        else:
            out[k] = _coerce(key, out[k], v)
    return out


def split_service(text: str) -> tuple[str | None, str]:
    """``SERVICE:section.key=value`` → (SERVICE, ``section.key=value``); no prefix → None.
    The ':' counts only before the first '=' (values may hold ':', e.g. endpoints)."""
    head, eq, _ = text.partition("=")
    if eq and ":" in head:
        service, _, rest = text.partition(":")
        return service.strip(), rest
    return None, text


def split_overrides(texts: Iterable[str], services: Iterable[str], default: str | None = None) -> dict[str, list[str]]:
    """The one override dialect, ``SERVICE:section.key=value`` (services' names), sorted
    by service. An unknown service, or a text without one when there is no ``default``,
    raises ConfigError naming it."""
    names = list(services)
    out: dict[str, list[str]] = {n: [] for n in names}
    for text in texts:
        service, kv = split_service(text)
        service = service if service is not None else default
        if service is None:
            raise ConfigError(text, f"override must look like SERVICE:section.key=value, SERVICE one of {names}")
        if service not in out:
            raise ConfigError(service, f"unknown service in override {text!r}; one of {names}")
        out[service].append(kv)
    return out


def parse_override(text: str) -> dict:
    """``a.b.c=VALUE`` → nested dict; VALUE is read as TOML, else as a bare string."""
    if "=" not in text:
        raise ConfigError(text, "override must look like section.key=value")
    path, raw = text.split("=", 1)
    path = path.strip()
    if not path or any(not p for p in path.split(".")):
        raise ConfigError(path, "empty key in override")
    try:
        value = tomllib.loads(f"x = {raw}")["x"]
    except tomllib.TOMLDecodeError:
        value = raw
    node: dict = {}
    root = node
    parts = path.split(".")
    for p in parts[:-1]:
        node[p] = {}
        node = node[p]
    node[parts[-1]] = value
    return root


def layered(defaults: dict, file: str | Path | None = None, overrides: Iterable[str] = (),
            validate: Callable[[dict], None] | None = None) -> dict:
    cfg = copy_data(defaults)
    if file:
        cfg = merge(cfg, load_toml(file))
    for o in overrides:
        cfg = merge(cfg, parse_override(o))
    if validate is not None:
        validate(cfg)
    return cfg


def require(cfg: dict, key: str, ok: bool, message: str) -> None:
    """Small helper for ``validate`` functions: raise ConfigError(key) unless ``ok``."""
    if not ok:
        raise ConfigError(key, message)


def get(cfg: dict, dotted: str) -> Any:
    node: Any = cfg
    for p in dotted.split("."):
        node = node[p]
    return node


def deep_merge(base: dict, extra: dict | None) -> dict:
    """``base`` with ``extra`` laid over it, table by table; new keys are added. For
    composing shipped defaults (a core's file, a site file); user input goes through
    :func:`merge`, which refuses unknown keys."""
    out = copy_data(base)
    for k, v in (extra or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy_data(v)
    return out


def load_core_defaults(defaults_path: str | Path, path: str | Path | None = None,
                       overrides: dict | None = None) -> dict:
    """A core's ``defaults.toml``, then an optional TOML file, then a dict (by section),
    strictly: a key the defaults do not have, or a value of the wrong type, is refused."""
    cfg = load_toml(defaults_path)
    if path is not None:
        cfg = merge(cfg, load_toml(path))
    return merge(cfg, overrides or {})
