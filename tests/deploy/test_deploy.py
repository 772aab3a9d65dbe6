"""deploy/: the unit verifies with systemd-analyze and keeps the rig's devices reachable; the
production config passes `microrig config check`; sysusers and install.sh work."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from daemon.cli.main import main as microrig

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"
UNIT = DEPLOY / "microrig.service"


def unit_directives(path: Path) -> dict[str, list[str]]:
    """section.key -> every value (systemd allows repeated keys)."""
    out: dict[str, list[str]] = {}
    section = ""
    for raw in path.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key}", []).append(value)
    return out


def exec_start_path() -> str:
    return unit_directives(UNIT)["Service.ExecStart"][0].split()[0]


@pytest.fixture(scope="module")
def offline_root(tmp_path_factory) -> Path:
    """A root with the host's unit tree (for the targets the unit names), the unit and a shim
    at its ExecStart path, so `systemd-analyze verify --root` checks everything, that included."""
    root = tmp_path_factory.mktemp("root")
    shutil.copytree("/lib/systemd/system", root / "usr/lib/systemd/system", symlinks=True)
    (root / "etc/systemd/system").mkdir(parents=True)
    shutil.copy(UNIT, root / "etc/systemd/system/microrig.service")
    shim = root / exec_start_path().lstrip("/")
    shim.parent.mkdir(parents=True)
    shim.write_text("#!/bin/sh\nexit 0\n")
    shim.chmod(0o755)
    return root


def verify(root: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        ["systemd-analyze", "verify", f"--root={root}", "/etc/systemd/system/microrig.service"],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_systemd_analyze_verify_is_clean(offline_root):
    result = verify(offline_root)
    assert result.returncode == 0, result.stderr
    assert result.stderr.strip() == ""  # no "Unknown key" / "Invalid ..." warnings either


def test_verify_catches_mistakes(offline_root):
    """The check above can fail: a bad directive or a missing ExecStart binary is reported."""
    unit = offline_root / "etc/systemd/system/microrig.service"
    good = unit.read_text()
    try:
        unit.write_text(
            good.replace("DevicePolicy=closed", "DevicePolicy=closed\nDeviceAllow=char-ttyUSB rwq")
        )
        assert "Invalid device rights" in verify(offline_root).stderr
        unit.write_text(good.replace(exec_start_path(), "/opt/nowhere/microrig"))
        assert verify(offline_root).returncode != 0
    finally:
        unit.write_text(good)


def test_unit_is_notify_watchdog_and_keeps_devices_and_realtime():
    d = unit_directives(UNIT)
    assert d["Service.Type"] == ["notify"] and d["Service.Restart"] == ["on-failure"]
    assert d["Service.WatchdogSec"] == ["2s"]
    assert d["Service.DevicePolicy"] == ["closed"]
    allowed = {v.split()[0] for v in d["Service.DeviceAllow"]}
    assert {"char-ttyUSB", "char-ttyACM", "char-usb_device"} <= allowed
    assert int(d["Service.LimitRTPRIO"][0]) >= 40
    for forbidden in ("Service.PrivateDevices", "Service.RestrictRealtime", "Service.MemoryDenyWriteExecute"):
        assert forbidden not in d, forbidden
    assert "dialout" in d["Service.SupplementaryGroups"][0]
    assert "AF_CAN" in d["Service.RestrictAddressFamilies"][0]


def test_security_exposure_is_ok():
    result = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", str(UNIT)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    match = re.search(r"Overall exposure level for microrig.service: ([0-9.]+)", result.stdout)
    assert match, result.stdout[-500:] + result.stderr
    assert float(match.group(1)) < 4.0  # systemd rates < 4 as "OK"


def stand_in_calibration() -> str:
    import datetime as dt

    from daemon.vision.calibration_file import Calibration, CameraCalibration, dumps_calibration
    from daemon.vision.camera_model import default_rig_cameras

    cam_i, cam_j = default_rig_cameras()
    cameras = {
        name: CameraCalibration(model, 0.01, 0.03, 125) for name, model in (("i", cam_i), ("j", cam_j))
    }
    return dumps_calibration(Calibration("rig1", dt.datetime.now(dt.UTC), cameras))


def test_production_config_passes_config_check(tmp_path, capsys):
    etc = tmp_path / "etc/microrig"
    (etc / "zenoh").mkdir(parents=True)
    shutil.copy(DEPLOY / "microrig.toml", etc)
    shutil.copy(DEPLOY / "zenoh/daemon.json5", etc / "zenoh")
    # `config check` loads the calibration the wizard writes on the rig: a stand-in with the
    # ideal models of the two configured cameras.
    (etc / "calibration.toml").write_text(stand_in_calibration())
    assert microrig(["config", "check", str(etc / "microrig.toml")]) == 0
    out = capsys.readouterr().out
    assert "OK: rig 'rig1' (hardware)" in out and "arz" in out
    # Without its security file the off-loopback listen is refused.
    (etc / "zenoh/daemon.json5").unlink()
    assert microrig(["config", "check", str(etc / "microrig.toml")]) == 1
    assert "security_file" in capsys.readouterr().err


def test_sysusers_creates_the_user_in_its_groups(tmp_path):
    (tmp_path / "etc").mkdir()
    for name in ("passwd", "group"):
        shutil.copy(f"/etc/{name}", tmp_path / "etc" / name)
    subprocess.run(
        ["systemd-sysusers", f"--root={tmp_path}", str(DEPLOY / "microrig.sysusers")],
        check=True,
        capture_output=True,
        timeout=60,
    )
    assert re.search(
        r"^microrig:x:\d+:\d+:.*:/var/lib/microrig:", (tmp_path / "etc/passwd").read_text(), re.M
    )
    groups = {
        line.split(":")[0]: line.split(":")[3] for line in (tmp_path / "etc/group").read_text().splitlines()
    }
    for g in ("dialout", "plugdev", "video"):
        assert "microrig" in groups[g].split(","), g


def test_install_script_stages_files_and_never_overwrites(tmp_path):
    env = {**os.environ, "DESTDIR": str(tmp_path)}
    cmd = ["bash", str(DEPLOY / "install.sh"), "--no-venv"]
    subprocess.run(cmd, env=env, check=True, capture_output=True, timeout=60)
    creds = tmp_path / "etc/microrig/zenoh/credentials"
    lines = creds.read_text().splitlines()
    assert [line.split(":")[0] for line in lines] == ["viewer", "operator"]
    assert all(len(line.split(":", 1)[1]) == 32 for line in lines) and lines[0] != lines[1]
    assert creds.stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "etc/systemd/system/microrig.service").read_text() == UNIT.read_text()
    config = tmp_path / "etc/microrig/microrig.toml"
    config.write_text(config.read_text() + "\n# local edit\n")
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, timeout=60).stdout
    assert "kept /etc/microrig/microrig.toml" in out
    assert config.read_text().endswith("# local edit\n") and (config.parent / "microrig.toml.dist").exists()
    assert creds.read_text().splitlines() == lines  # passwords are not regenerated
    bad = subprocess.run([*cmd, "--bogus"], env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "unknown option" in bad.stderr


def test_udev_rules_are_well_formed():
    pair = re.compile(r'^\s*([A-Z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*$')
    for n, line in enumerate((DEPLOY / "99-microrig.rules").read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        for part in line.split(","):
            assert pair.match(part), f"line {n}: {part!r}"
    links = re.findall(r'SYMLINK\+="([^"]+)"', (DEPLOY / "99-microrig.rules").read_text())
    toml = (DEPLOY / "microrig.toml").read_text()
    for port in re.findall(r'port = "(/dev/[^"]+)"', toml):
        assert port.removeprefix("/dev/") in links, port


def _path_without(tmp_path: Path, *missing: str) -> str:
    """A PATH holding every command of the host's PATH except ``missing``."""
    bindir = tmp_path / "bin-without-" / "-".join(missing)
    bindir.mkdir(parents=True)
    for d in os.environ["PATH"].split(os.pathsep):
        if not os.path.isdir(d):
            continue
        for entry in os.scandir(d):
            link = bindir / entry.name
            if entry.name not in missing and not link.exists() and os.access(entry.path, os.X_OK):
                link.symlink_to(entry.path)
    path = str(bindir)
    for tool in missing:
        assert shutil.which(tool, path=path) is None
    return path


def test_install_script_needs_no_openssl(tmp_path):
    """Issue 14 §1: without openssl, install.sh wrote empty passwords and said OK. The
    passwords now come from Python's `secrets`."""
    env = {**os.environ, "DESTDIR": str(tmp_path / "root"), "PATH": _path_without(tmp_path, "openssl")}
    result = subprocess.run(
        ["bash", str(DEPLOY / "install.sh"), "--no-venv"], env=env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    lines = (tmp_path / "root/etc/microrig/zenoh/credentials").read_text().splitlines()
    assert [line.split(":")[0] for line in lines] == ["viewer", "operator"]
    passwords = [line.split(":", 1)[1] for line in lines]
    assert all(re.fullmatch(r"[0-9a-f]{32}", p) for p in passwords) and passwords[0] != passwords[1]


def test_install_script_fails_loudly_when_it_cannot_make_passwords(tmp_path):
    env = {**os.environ, "DESTDIR": str(tmp_path), "PYTHON_SYS": str(tmp_path / "no-python3")}
    result = subprocess.run(
        ["bash", str(DEPLOY / "install.sh"), "--no-venv"], env=env, capture_output=True, text=True, timeout=60
    )
    assert result.returncode != 0
    assert "cannot generate a password" in result.stderr
    assert "done" not in result.stdout.splitlines()[-1:]
    zenoh = tmp_path / "etc/microrig/zenoh"
    assert not (zenoh / "credentials").exists() and not (zenoh / "credentials.new").exists()


def test_unit_says_where_recordings_go_and_caches_numba():
    d = unit_directives(UNIT)
    assert "microrig/recordings" in d["Service.StateDirectory"][0].split()
    assert d["Service.CacheDirectory"] == ["microrig"]
    env = " ".join(d["Service.Environment"]).split()
    assert "NUMBA_CACHE_DIR=/var/cache/microrig/numba" in env
    text = UNIT.read_text()
    assert "/var/lib/microrig/recordings" in text and "ReadWritePaths=" in text


def _fake_apt(tmp_path: Path, locked_runs: int) -> dict[str, str]:
    """dpkg-query says every package is missing; apt-get fails on a held lock `locked_runs`
    times, then succeeds. Returns the environment for install-system-deps.sh."""
    bindir = tmp_path / "fake-apt"
    bindir.mkdir(parents=True)
    count = tmp_path / "apt-runs"
    (bindir / "dpkg-query").write_text("#!/bin/sh\nexit 1\n")
    (bindir / "apt-get").write_text(
        "#!/bin/sh\n"
        f"n=$(cat {count} 2>/dev/null || echo 0); echo $((n + 1)) > {count}\n"
        f'if [ "$n" -lt {locked_runs} ]; then\n'
        "  echo 'E: Could not get lock /var/lib/dpkg/lock-frontend. It is held by process 4242' >&2\n"
        "  exit 100\nfi\nexit 0\n"
    )
    for f in bindir.iterdir():
        f.chmod(0o755)
    return {**os.environ, "PATH": f"{bindir}:{os.environ['PATH']}", "APT_LOCK_RETRY": "1"}


@pytest.mark.skipif(os.getuid() != 0, reason="install-system-deps.sh runs apt-get directly only as root")
def test_system_deps_retry_a_held_apt_lock_then_fail_with_a_hint(tmp_path):
    script = ["bash", str(DEPLOY / "install-system-deps.sh")]
    result = subprocess.run(
        script, env=_fake_apt(tmp_path / "brief", locked_runs=2), capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr  # waited out a lock held for two tries
    assert "retrying" in result.stderr
    env = {**_fake_apt(tmp_path / "held", locked_runs=1000), "APT_LOCK_WAIT": "3"}
    result = subprocess.run(script, env=env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert "still held after 3 s" in result.stderr and "run this again" in result.stderr
