"""compose.yaml: valid against the compose-spec schema, consistent with services/, and
shaped so that a first `docker compose up` works from nothing. These read the files;
scripts/compose-check runs them for real (Docker engine, images, the pipeline)."""
import re
import shutil
import subprocess
import sys
import tomllib
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((REPO / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]
FOLDERS = sorted(p.name for p in (REPO / "services").iterdir() if p.is_dir())
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
DOCKERFILE = (REPO / "services" / "Dockerfile").read_text()
# containers that are clients of the bus (everything but the router and the one-shot init)
CLIENTS = sorted(n for n, s in SERVICES.items()
                 if (s.get("labels") or {}).get("robovie.service") or (s.get("labels") or {}).get("robovie.role") == "simulator")


def identity(name: str) -> str:
    labels = SERVICES[name].get("labels") or {}
    return labels.get("robovie.service") or name


def default_of(value: str, var: str) -> str:
    """The default of ``${VAR:-default}`` in a compose value (and it must be that form)."""
    m = re.fullmatch(r"\$\{" + var + r":-([^}]*)\}", value)
    assert m, f"{value!r} is not ${{{var}:-default}}"
    return m[1]


def test_validates_against_the_compose_spec_schema():
    exe = shutil.which("check-jsonschema") or str(Path(sys.executable).with_name("check-jsonschema"))
    r = subprocess.run([exe, "--builtin-schema", "vendor.compose-spec", str(REPO / "compose.yaml")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_service_folder_has_a_container_and_every_container_a_folder():
    labelled = {}
    for name, svc in SERVICES.items():
        target = (svc.get("labels") or {}).get("robovie.service")
        if target:
            labelled.setdefault(target, []).append(name)
            assert target in FOLDERS, f"{name} points at services/{target}, which does not exist"
    assert sorted(labelled) == FOLDERS == sorted(
        ["usb-bridge", "fusion", "slope-estimator", "corrector", "recorder"])
    for folder in FOLDERS:
        for f in ("main.py", "README.md"):
            assert (REPO / "services" / folder / f).exists(), f"services/{folder}/{f} missing"
        # its defaults ship inside the package (a plain pip install configures it)
        assert (REPO / "src/robovie/stages/defaults" / f"{folder}.toml").exists(), folder


def test_standard_images_are_the_defaults_and_the_router_is_pinned_to_the_python_zenoh_version():
    router = SERVICES["zenoh-router"]
    assert default_of(router["image"], "ROBOVIE_ZENOH_IMAGE") == f"eclipse/zenoh:{version('eclipse-zenoh')}"
    assert f"eclipse-zenoh=={version('eclipse-zenoh')}" in PYPROJECT["project"]["dependencies"]
    # eclipse/zenoh's own entry point by default; the project's image runs the same config file
    assert default_of(router["entrypoint"], "ROBOVIE_ZENOH_ENTRYPOINT") == "/entrypoint.sh"
    assert router["command"] == ["--config", "/etc/zenoh/router.json5"]
    assert "./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro" in router["volumes"]
    build = SERVICES["secrets-init"]["build"]
    assert build["dockerfile"] == "services/Dockerfile"
    assert default_of(build["args"]["ROBOVIE_BASE_IMAGE"], "ROBOVIE_BASE_IMAGE") == "python:3.11-slim"
    assert "ARG ROBOVIE_BASE_IMAGE=python:3.11-slim" in DOCKERFILE
    assert "FROM ${ROBOVIE_BASE_IMAGE}" in DOCKERFILE


def test_one_image_built_once_and_never_pulled():
    built = [n for n, s in SERVICES.items() if "build" in s]
    assert built == ["secrets-init"], "one build: the others reuse its image"
    image = SERVICES["secrets-init"]["image"]
    assert image == f"robovie-stab:{PYPROJECT['project']['version']}"
    for name, svc in SERVICES.items():
        if name != "zenoh-router":
            assert svc["image"] == image and svc.get("pull_policy") == "never", name


def test_the_image_installs_the_package_non_editable_and_carries_the_services():
    installs = [l for l in DOCKERFILE.splitlines() if re.search(r"\bpip install\b", l)]
    assert installs and not any(re.search(r"\s-e\b|--editable", l) for l in installs)
    assert any(re.search(r"pip install .*\s\.(\s|$)", l) for l in installs)
    data = PYPROJECT["tool"]["setuptools"]["data-files"]
    for folder in FOLDERS:
        # the shell only: its defaults are package data (stages/defaults/<service>.toml)
        assert data[f"share/robovie-stab/services/{folder}"] == [f"services/{folder}/main.py"], folder
    assert "stages/defaults/*.toml" in PYPROJECT["tool"]["setuptools"]["package-data"]["robovie"]


def test_dockerignore_keeps_the_venv_git_and_recordings_out_of_the_build_context():
    ignored = {l.strip() for l in (REPO / ".dockerignore").read_text().splitlines()
               if l.strip() and not l.startswith("#")}
    for pattern in ("**/.venv", ".git", "recordings"):
        assert pattern in ignored
    for needed in ("src", "services", "pyproject.toml", "README.md"):
        assert needed not in ignored and needed in DOCKERFILE


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_exec_form_init_restart_and_no_repository_paths_at_run_time(name):
    svc = SERVICES[name]
    assert isinstance(svc["command"], list), "exec-form command"
    assert svc.get("init") is True
    assert svc.get("restart") in ("unless-stopped", "always", "on-failure")
    assert "ROBOVIE_SERVICES_DIR" not in (svc.get("environment") or {})
    for vol in svc.get("volumes", []):
        src = vol.split(":", 1)[0]
        if src.startswith(("./", "/")):
            assert vol == "./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro", \
                f"{name} mounts {src}: the installed package carries what a service needs"
        else:
            assert src in COMPOSE["volumes"], f"{name}: volume {src} is not declared"


@pytest.mark.parametrize("name", CLIENTS)
def test_every_client_connects_to_the_router_runs_from_the_package_and_has_a_status_healthcheck(name):
    svc = SERVICES[name]
    cmd = svc["command"]
    i = cmd.index("--connect")
    assert cmd[i + 1] == "tcp/zenoh-router:7447"
    assert "--config" not in cmd, "the shipped config, changed with --set"
    ident = identity(name)
    if ident in FOLDERS:  # a service: its shell from the installed package (pyproject data-files)
        assert cmd[:2] == ["python", f"/opt/robovie/share/robovie-stab/services/{ident}/main.py"]
    else:
        assert cmd[0] == "robovie"
    test = svc["healthcheck"]["test"]
    assert test[:5] == ["CMD", "robovie", "status", ident, "--json"], "healthy = it answers its own status"
    assert test[test.index("--connect") + 1] == "tcp/zenoh-router:7447"
    hc = svc["healthcheck"]
    assert "start_interval" not in hc, "needs Docker API 1.44; Debian's engine is older"
    deps = svc["depends_on"]
    assert deps["secrets-init"]["condition"] == "service_completed_successfully"
    assert "zenoh-router" in deps


def test_first_start_credentials_come_from_an_init_service_and_each_service_sees_only_its_own():
    init = SERVICES["secrets-init"]
    script = " ".join(init["command"])
    assert "robovie secrets init --dir /secrets" in script
    assert "secrets:/secrets" in init["volumes"]
    assert "secrets" not in COMPOSE, "no host files: a fresh machine has none"
    copied = set(re.search(r"for id in ([^;]+);", script)[1].split())
    assert copied == {identity(n) for n in CLIENTS}
    for name in CLIENTS:
        svc = SERVICES[name]
        ident = identity(name)
        own = f"id-{ident}:/var/lib/robovie/identity:ro"
        assert own in svc["volumes"], name
        others = [v for v in svc["volumes"] if v.startswith(("id-", "secrets:")) and v != own]
        assert not others, f"{name} sees other identities' credentials: {others}"
        assert f"id-{ident}:/identity/{ident}" in init["volumes"]
        env = svc["environment"]
        assert env["ROBOVIE_ZENOH_SECURE"] == "1"
        assert env["ROBOVIE_ZENOH_CREDENTIALS"] == "/var/lib/robovie/identity/credentials.json"
    router = SERVICES["zenoh-router"]
    assert router["depends_on"]["secrets-init"]["condition"] == "service_completed_successfully"
    assert "id-router:/var/lib/robovie/router:ro" in router["volumes"]
    assert "/identity/router/router-dictionary.txt" in script


def test_only_the_bridge_sees_the_usb_device_and_profiles_split_sim_and_robot():
    with_devices = [n for n, s in SERVICES.items() if s.get("devices")]
    assert with_devices == ["usb-bridge"]
    assert SERVICES["usb-bridge"]["devices"] == ["${ROBOVIE_USB_BUS:-/dev/bus/usb}:/dev/bus/usb"]
    assert SERVICES["usb-bridge"]["profiles"] == ["robot"]
    assert "sim" in SERVICES["usb-bridge-sim"]["profiles"] and "sim" in SERVICES["sim"]["profiles"]
    # the robot profile's bridge drives libusb; the sim one the simulator's socket
    robot, sim = SERVICES["usb-bridge"]["command"], SERVICES["usb-bridge-sim"]["command"]
    assert robot[robot.index("--set") + 1] == 'usb.backend="libusb"'
    assert 'usb.backend="sim"' in sim and 'usb.sim_socket="/run/robovie/sim.sock"' in sim
    assert "sim-socket:/run/robovie" in SERVICES["usb-bridge-sim"]["volumes"]
    # the rest of the pipeline has no profile: it starts with either
    for name in ("fusion", "slope-estimator", "corrector", "recorder", "zenoh-router", "secrets-init"):
        assert "profiles" not in SERVICES[name], name
    assert (REPO / ".env").read_text().strip() == "COMPOSE_PROFILES=sim"


def test_the_recorder_writes_to_a_named_volume():
    rec = SERVICES["recorder"]
    assert "recordings" in COMPOSE["volumes"]
    assert "recordings:/recordings" in rec["volumes"]
    assert 'recorder.directory="/recordings"' in rec["command"]


def test_the_router_is_published_on_a_configurable_host_port():
    assert SERVICES["zenoh-router"]["ports"] == ["${ROBOVIE_ZENOH_PUBLISH:-7447}:7447"]


def test_robovie_up_finds_the_services_a_non_editable_install_carries(monkeypatch, tmp_path):
    import robovie.cli.up as launcher
    monkeypatch.delenv("ROBOVIE_SERVICES_DIR", raising=False)
    assert launcher._services_dir() == REPO / "services"          # a checkout
    monkeypatch.setattr(launcher, "REPO_ROOT", tmp_path / "site-packages-parent")
    monkeypatch.setattr(sys, "prefix", str(tmp_path / "venv"))
    assert launcher._services_dir() == tmp_path / "venv" / "share" / "robovie-stab" / "services"
    monkeypatch.setenv("ROBOVIE_SERVICES_DIR", str(tmp_path / "mine"))
    assert launcher._services_dir() == tmp_path / "mine"


def _router(*args):
    return subprocess.run([sys.executable, "-m", "robovie.cli", "router", *args],
                          capture_output=True, text=True, timeout=60)


def test_robovie_router_config_file_refuses_bad_input_with_a_reason(tmp_path):
    r = _router("--config", str(tmp_path / "nope.json5"))
    assert r.returncode == 2 and "no config file" in r.stderr
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    r = _router("--config", str(bad))
    assert r.returncode == 2 and "not a valid Zenoh config" in r.stderr
    peer = tmp_path / "peer.json5"
    peer.write_text('{ mode: "peer" }')
    r = _router("--config", str(peer))
    assert r.returncode == 2 and 'not "router"' in r.stderr
    # the compose router's own file, before secrets-init has written the dictionary
    r = _router("--config", str(REPO / "deploy/zenoh/router.json5"))
    assert r.returncode == 2 and "router-dictionary.txt" in r.stderr and "secrets init" in r.stderr


def test_robovie_router_config_file_is_the_deployment_config(tmp_path):
    text = (REPO / "deploy/zenoh/router.json5").read_text()
    dic = tmp_path / "router-dictionary.txt"
    dic.write_text("tools:x\n")
    cfg = tmp_path / "router.json5"
    cfg.write_text(text.replace("/var/lib/robovie/router/router-dictionary.txt", str(dic)))
    r = _router("--config", str(cfg), "--print-config")
    assert r.returncode == 0, r.stderr
    assert str(dic) in r.stdout and "access_control" in r.stdout
