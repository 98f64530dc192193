"""compose.yaml: valid against the compose-spec schema, and consistent with services/.
(No Docker engine runs here, so the file is checked, not run.)"""
import shutil
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((REPO / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]
FOLDERS = sorted(p.name for p in (REPO / "services").iterdir() if p.is_dir())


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


def test_router_is_pinned_to_the_python_zenoh_version():
    image = SERVICES["zenoh-router"]["image"]
    assert image == f"eclipse/zenoh:{version('eclipse-zenoh')}"


@pytest.mark.parametrize("name", sorted(SERVICES))
def test_exec_form_init_restart_and_mounted_configs(name):
    svc = SERVICES[name]
    assert isinstance(svc["command"], list), "exec-form command"
    assert svc.get("init") is True
    assert svc.get("restart") in ("unless-stopped", "always", "on-failure")
    for vol in svc.get("volumes", []):
        src = vol.split(":", 1)[0]
        if src.startswith("./"):
            assert (REPO / src).exists(), f"{name} mounts {src}, which does not exist"
    if name != "zenoh-router":
        assert "--connect" in svc["command"], "services are clients of the router"
        cfg_args = [svc["command"][i + 1] for i, a in enumerate(svc["command"]) if a == "--config"]
        for c in cfg_args:
            assert any(v.endswith(":" + c + ":ro") for v in svc.get("volumes", [])), f"{c} not mounted"


def test_only_the_bridge_sees_the_usb_device_and_profiles_split_sim_and_robot():
    with_devices = [n for n, s in SERVICES.items() if s.get("devices")]
    assert with_devices == ["usb-bridge"]
    assert "robot" in SERVICES["usb-bridge"]["profiles"]
    assert "sim" in SERVICES["usb-bridge-sim"]["profiles"] and "sim" in SERVICES["sim"]["profiles"]
    assert "recordings" in COMPOSE["volumes"]
    assert any(v.startswith("recordings:") for v in SERVICES["recorder"]["volumes"])
    assert (REPO / ".env").read_text().strip() == "COMPOSE_PROFILES=sim"
