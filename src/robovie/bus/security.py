"""Credentials and access control for a secure bus (issue 9). Pure: files and names, no
Zenoh (the router session and each process's usrpwd config are built in
:mod:`robovie.bus.session` and :mod:`robovie.bus.router`).

* Every process has an **identity** (a Zenoh usrpwd username): the pipeline services, the
  simulator, the visual-gyro sources (``vgyro-sim``, ``camera``), and the operators'
  ``launcher`` and ``tools`` (CLI tools, tests' probes). ``robovie secrets init`` writes one
  random password per identity to ``<dir>/<identity>.json`` and the router's
  ``router-dictionary.txt`` (``user:password`` lines); files 0600, the directory 0700, and
  never inside the repository.
* The rules are Zenoh's own ``access_control`` (``robovie/config/acl.json5``): deny by
  default, everyone authenticated may observe, each identity may write only its own keys.
  ``robovie router`` is a Zenoh session in router mode that enforces them locally (the
  compose deployment runs the ``eclipse/zenoh`` router with the same rules).
"""
from __future__ import annotations

import json
import os
import secrets as _secrets
import stat
from importlib import resources
from pathlib import Path

IDENTITIES = ("usb-bridge", "fusion", "slope-estimator", "corrector", "recorder", "sim",
              "vgyro-sim", "camera", "launcher", "tools")
TOOLS_IDENTITY = "tools"           # CLI tools and anything without an identity of its own
DICTIONARY_NAME = "router-dictionary.txt"
PASSWORD_BYTES = 24                # token_urlsafe: ~32 chars of [A-Za-z0-9_-], never ':'


class SecretsError(RuntimeError):
    pass


def default_secrets_dir() -> Path:
    env = os.environ.get("ROBOVIE_SECRETS_DIR")
    if env:
        return Path(env).expanduser()
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "robovie" / "secrets"


def acl_path() -> Path:
    return Path(str(resources.files("robovie").joinpath("config/acl.json5")))


def acl_text() -> str:
    """The access_control object as JSON5 text (parsed by Zenoh itself)."""
    return acl_path().read_text()


def identity_for(slot_name: str | None) -> str:
    """The identity a process authenticates as: its slot if that is an identity, else tools."""
    return slot_name if slot_name in IDENTITIES else TOOLS_IDENTITY


def credentials_path(secrets_dir: str | Path, identity: str) -> Path:
    if identity not in IDENTITIES:
        raise SecretsError(f"unknown identity {identity!r} (one of {', '.join(IDENTITIES)})")
    return Path(secrets_dir).expanduser() / f"{identity}.json"


def dictionary_path(secrets_dir: str | Path) -> Path:
    return Path(secrets_dir).expanduser() / DICTIONARY_NAME


def _inside_repo(path: Path) -> bool:
    repo = Path(__file__).resolve().parents[3]
    if not (repo / ".git").exists():
        return False
    try:
        path.resolve().relative_to(repo)
        return True
    except ValueError:
        return False


def _write_private(path: Path, text: str) -> None:
    """Create ``path`` with mode 0600 from the start (no window with wider permissions)."""
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, text.encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.chmod(tmp, 0o600)
    os.replace(tmp, path)


def init_secrets(secrets_dir: str | Path | None = None, force: bool = False) -> dict:
    """Create the credentials (missing ones only, unless ``force``) and rewrite the router's
    dictionary from them. Returns ``{"dir", "created", "kept", "dictionary"}``."""
    d = Path(secrets_dir).expanduser() if secrets_dir else default_secrets_dir()
    if _inside_repo(d):
        raise SecretsError(f"{d} is inside the repository: credentials must live outside it")
    d.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(d, 0o700)
    created, kept, users = [], [], {}
    for ident in IDENTITIES:
        p = credentials_path(d, ident)
        if p.exists() and not force:
            users[ident] = load_credentials(p)[1]
            kept.append(ident)
            continue
        pw = _secrets.token_urlsafe(PASSWORD_BYTES)
        _write_private(p, json.dumps({"user": ident, "password": pw}) + "\n")
        users[ident] = pw
        created.append(ident)
    dic = dictionary_path(d)
    _write_private(dic, "".join(f"{u}:{pw}\n" for u, pw in users.items()))
    return {"dir": str(d), "created": created, "kept": kept, "dictionary": str(dic)}


def load_credentials(path: str | Path) -> tuple[str, str]:
    """(user, password) from a credentials file; refuses one others can read."""
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except OSError as e:
        raise SecretsError(f"no credentials at {p} ({e.strerror}); run `robovie secrets init`") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO) and not os.environ.get("ROBOVIE_SECRETS_ALLOW_SHARED"):
        raise SecretsError(f"{p} is readable by others (mode {stat.S_IMODE(st.st_mode):o}); chmod 600 it")
    try:
        d = json.loads(p.read_text())
        user, pw = d["user"], d["password"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SecretsError(f"{p}: not a credentials file ({e!r})") from None
    if not (isinstance(user, str) and isinstance(pw, str) and user and pw):
        raise SecretsError(f"{p}: user and password must be non-empty strings")
    return user, pw


def resolve_credentials(zcfg: dict, slot_name: str | None) -> tuple[str, str]:
    """The credentials of this process in secure mode: ``zenoh.credentials`` /
    ``$ROBOVIE_ZENOH_CREDENTIALS`` if set, else ``<secrets_dir>/<identity>.json``."""
    explicit = os.environ.get("ROBOVIE_ZENOH_CREDENTIALS") or zcfg.get("credentials", "")
    if explicit:
        return load_credentials(explicit)
    sdir = zcfg.get("secrets_dir") or default_secrets_dir()
    ident = zcfg.get("user") or identity_for(slot_name)
    return load_credentials(credentials_path(sdir, ident))


def secure_enabled(zcfg: dict) -> bool:
    env = os.environ.get("ROBOVIE_ZENOH_SECURE", "")
    if env:
        return env.lower() not in ("0", "false", "no", "")
    return bool(zcfg.get("secure", False))
