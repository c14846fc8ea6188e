"""Static checks for the systemd units and the udev rules in ``systemd/``.

* ``systemd-analyze verify`` on the three units (the worker template as an instance). ``verify``
  exits 0 on mere warnings such as an unknown key, so the test looks at what it prints,
  not only at its exit status.
* ``udevadm verify`` on the rules file where that exists (systemd >= 253), plus a
  plain-Python syntax check that always runs.
* Plain-Python checks that the units keep the keys the daemon relies on, and that the
  recorder unit keeps the workers' hardening and runs a command line ``percept record``
  accepts.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SYSTEMD_DIR = Path(__file__).resolve().parents[1] / "systemd"
DAEMON_UNIT = "percept.service"
WORKER_TEMPLATE = "percept-worker@.service"
WORKER_INSTANCE = "percept-worker@sonar_map.service"
RECORD_UNIT = "percept-record.service"
UDEV_RULES = "60-percept-serial.rules"
INSTALLED_BINARY = "/opt/percept/bin/percept"

# Words that identify a line of verify output as being about our units.
OUR_MARKERS = ("percept.service", "percept-worker@", "percept-record")
# Lines about units shipped by the host (systemd-analyze also loads their dependencies).
HOST_UNIT_DIRS = (
    "/lib/systemd/",
    "/usr/lib/systemd/",
    "/etc/systemd/",
    "/run/systemd/",
    "/usr/local/lib/systemd/",
)


# --------------------------------------------------------------------------- helpers


def _systemd_analyze() -> str:
    exe = shutil.which("systemd-analyze")
    if exe is None:
        pytest.skip("systemd-analyze is not installed")
    return exe


def _stand_in_executable() -> str:
    """An existing executable to put in place of /opt/percept/bin/percept."""
    for candidate in (shutil.which("percept"), sys.executable):
        if candidate and os.path.isabs(candidate) and os.access(candidate, os.X_OK):
            return candidate
    pytest.fail("found no executable to stand in for /opt/percept/bin/percept")


def _copy_units(dest: Path, *, edit=None) -> Path:
    """Copy the units into ``dest`` with ExecStart pointing at a real executable."""
    exe = _stand_in_executable()
    for name in (DAEMON_UNIT, WORKER_TEMPLATE, RECORD_UNIT):
        text = (SYSTEMD_DIR / name).read_text(encoding="utf-8")
        assert INSTALLED_BINARY in text, f"{name}: ExecStart no longer uses {INSTALLED_BINARY}"
        text = text.replace(INSTALLED_BINARY, exe)
        if edit is not None:
            text = edit(name, text)
        (dest / name).write_text(text, encoding="utf-8")
    return dest


def _verify(unit_dir: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ)
    env.update(
        SYSTEMD_LOG_LEVEL="info",  # notices (e.g. deprecated settings) must show up too
        SYSTEMD_LOG_TARGET="console",
        SYSTEMD_LOG_COLOR="0",
        SYSTEMD_LOG_LOCATION="0",
        SYSTEMD_PAGER="cat",
    )
    # The instance has no file of its own: verify loads the template from the same
    # directory, which also provides percept.service for the worker's Wants=/After=.
    return subprocess.run(
        [
            _systemd_analyze(),
            "verify",
            "--man=no",
            str(unit_dir / DAEMON_UNIT),
            str(unit_dir / WORKER_INSTANCE),
            str(unit_dir / RECORD_UNIT),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
        check=False,
    )


def _is_host_noise(line: str) -> bool:
    """A line about some other unit on this host, or systemd-analyze small talk."""
    if any(marker in line for marker in OUR_MARKERS):
        return False
    return any(d in line for d in HOST_UNIT_DIRS) or not line.strip()


def _complaints(result: subprocess.CompletedProcess[str], unit_dir: Path) -> list[str]:
    lines = (result.stdout + result.stderr).splitlines()
    ours = [
        line
        for line in lines
        if any(marker in line for marker in OUR_MARKERS) or str(unit_dir) in line
    ]
    if result.returncode != 0 and not ours:
        # Failed without naming our units: report everything rather than pass silently.
        ours = [line for line in lines if not _is_host_noise(line)] or [
            f"systemd-analyze verify exited {result.returncode} without output"
        ]
    return ours


# --------------------------------------------------------------------- systemd-analyze


def test_systemd_analyze_verify_is_clean(tmp_path: Path) -> None:
    unit_dir = _copy_units(tmp_path)
    result = _verify(unit_dir)
    complaints = _complaints(result, unit_dir)
    assert not complaints, "systemd-analyze verify complained:\n" + "\n".join(complaints)


def test_systemd_analyze_verify_catches_a_typo(tmp_path: Path) -> None:
    """Guard against the check above passing vacuously (e.g. output going elsewhere)."""

    def typo(name: str, text: str) -> str:
        if name != WORKER_TEMPLATE:
            return text
        return text.replace("\nWatchdogSec=", "\nWatchdgSec=", 1)

    unit_dir = _copy_units(tmp_path, edit=typo)
    complaints = _complaints(_verify(unit_dir), unit_dir)
    assert any("WatchdgSec" in line for line in complaints), complaints


def test_systemd_analyze_verify_catches_a_typo_in_the_recorder(tmp_path: Path) -> None:
    """The same for the recorder unit: verify does look at it."""

    def typo(name: str, text: str) -> str:
        if name != RECORD_UNIT:
            return text
        return text.replace("\nTimeoutStopSec=", "\nTimeoutStpSec=", 1)

    unit_dir = _copy_units(tmp_path, edit=typo)
    complaints = _complaints(_verify(unit_dir), unit_dir)
    assert any("TimeoutStpSec" in line for line in complaints), complaints


# ------------------------------------------------------------------------------- udev


def test_udevadm_verify_rules() -> None:
    udevadm = shutil.which("udevadm")
    if udevadm is None:
        pytest.skip("udevadm is not installed")
    probe = subprocess.run(
        [udevadm, "verify", "--help"], capture_output=True, text=True, timeout=30, check=False
    )
    if probe.returncode != 0:
        pytest.skip("this udevadm has no 'verify' subcommand (needs systemd >= 253)")
    result = subprocess.run(
        [udevadm, "verify", "--resolve-names=never", str(SYSTEMD_DIR / UDEV_RULES)],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr


_UDEV_TOKEN = re.compile(
    r"""\s*(?P<key>[A-Z_]+)(?:\{(?P<attr>[^}]+)\})?\s*(?P<op>==|!=|\+=|-=|:=|=)\s*"(?P<value>[^"]*)"\s*"""
)
_UDEV_MATCH_KEYS = {
    "ACTION", "DEVPATH", "KERNEL", "KERNELS", "NAME", "SYMLINK", "SUBSYSTEM", "SUBSYSTEMS",
    "DRIVER", "DRIVERS", "ATTR", "ATTRS", "SYSCTL", "ENV", "CONST", "TAG", "TAGS", "TEST",
    "PROGRAM", "RESULT",
}  # fmt: skip
_UDEV_ASSIGN_KEYS = {
    "NAME", "SYMLINK", "OWNER", "GROUP", "MODE", "SECLABEL", "ATTR", "SYSCTL", "ENV", "TAG",
    "RUN", "LABEL", "GOTO", "IMPORT", "OPTIONS",
}  # fmt: skip


def _udev_rules() -> list[tuple[int, str]]:
    lines = (SYSTEMD_DIR / UDEV_RULES).read_text(encoding="utf-8").splitlines()
    return [(n, line) for n, line in enumerate(lines, 1) if line.strip() and line[0] != "#"]


def test_udev_rules_parse() -> None:
    """Rough syntax check that also runs where ``udevadm verify`` is unavailable."""
    rules = _udev_rules()
    assert rules, "no active rules"
    for lineno, line in rules:
        tokens = []
        for part in line.split(","):  # fine for these rules: no value contains a comma
            match = _UDEV_TOKEN.fullmatch(part)
            assert match, f"{UDEV_RULES}:{lineno}: cannot parse {part!r}"
            tokens.append(match)
        matches = [t for t in tokens if t["op"] in ("==", "!=")]
        assigns = [t for t in tokens if t["op"] not in ("==", "!=")]
        assert matches and assigns, f"{UDEV_RULES}:{lineno}: needs match and assignment keys"
        for t in matches:
            assert t["key"] in _UDEV_MATCH_KEYS, f"{UDEV_RULES}:{lineno}: {t['key']} can't match"
        for t in assigns:
            assert t["key"] in _UDEV_ASSIGN_KEYS, f"{UDEV_RULES}:{lineno}: {t['key']} can't assign"
            if t["key"] == "MODE":
                assert t["value"] == "0660", f"{UDEV_RULES}:{lineno}: MODE should be 0660"


def test_udev_serial_rules_keep_modemmanager_away() -> None:
    for lineno, line in _udev_rules():
        if 'SYMLINK+="percept/' in line and 'SUBSYSTEM=="tty"' in line:
            assert 'ENV{ID_MM_DEVICE_IGNORE}="1"' in line, f"{UDEV_RULES}:{lineno}"
            assert 'GROUP="dialout"' in line, f"{UDEV_RULES}:{lineno}"


# ------------------------------------------------------------------- required contents


def _parse_unit(name: str) -> dict[str, dict[str, list[str]]]:
    """Minimal unit-file parser keeping repeated keys (DeviceAllow= etc.) in order."""
    sections: dict[str, dict[str, list[str]]] = {}
    current: dict[str, list[str]] | None = None
    text = (SYSTEMD_DIR / name).read_text(encoding="utf-8").replace("\\\n", " ")
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], {})
            continue
        assert current is not None, f"{name}: key outside a section: {line!r}"
        key, sep, value = line.partition("=")
        assert sep, f"{name}: not a key=value line: {line!r}"
        current.setdefault(key.strip(), []).append(value.strip())
    return sections


def _last(unit: dict[str, dict[str, list[str]]], section: str, key: str) -> str | None:
    values = unit.get(section, {}).get(key)
    return values[-1] if values else None


def _is_true(value: str | None) -> bool:
    return value is not None and value.lower() in ("1", "yes", "true", "on")


@pytest.mark.parametrize("name", [DAEMON_UNIT, WORKER_TEMPLATE])
def test_common_required_keys(name: str) -> None:
    unit = _parse_unit(name)
    svc = "Service"
    assert _last(unit, svc, "Type") == "notify"  # not notify-reload: systemd 252
    assert _last(unit, svc, "NotifyAccess") == "main"
    assert _last(unit, svc, "WatchdogSec")
    assert _last(unit, svc, "Restart") == "on-failure"
    assert _last(unit, svc, "DevicePolicy") == "closed"
    assert _is_true(_last(unit, svc, "DynamicUser"))
    assert _last(unit, svc, "CapabilityBoundingSet") == ""
    assert _is_true(_last(unit, svc, "NoNewPrivileges"))
    assert _last(unit, svc, "ExecReload") == "/bin/kill -HUP $MAINPID"
    assert "PYTHONUNBUFFERED=1" in unit[svc].get("Environment", [])
    # These would hide hot-plugged sensors, can0 and the Zenoh links.
    assert not _is_true(_last(unit, svc, "PrivateDevices"))
    assert not _is_true(_last(unit, svc, "PrivateNetwork"))
    assert "MemoryDenyWriteExecute" not in unit[svc]
    assert _last(unit, "Install", "WantedBy") == "multi-user.target"


def test_daemon_unit_keys() -> None:
    unit = _parse_unit(DAEMON_UNIT)
    svc = unit["Service"]
    assert svc["ExecStart"] == [f"{INSTALLED_BINARY} run --config /etc/percept/percept.toml"]
    groups = " ".join(svc.get("SupplementaryGroups", [])).split()
    assert "dialout" in groups and "video" in groups
    allowed = svc.get("DeviceAllow", [])
    for entry in (
        "char-ttyUSB rw",
        "char-ttyACM rw",
        "char-ttyS rw",
        "char-video4linux rw",
        "char-iio r",
        "/dev/ptmx rw",
        "char-pts rw",
    ):
        assert entry in allowed, f"DeviceAllow={entry} missing"
    families = " ".join(svc["RestrictAddressFamilies"]).split()
    assert {"AF_UNIX", "AF_INET", "AF_INET6", "AF_CAN", "AF_NETLINK"} <= set(families)
    for key in ("ConfigurationDirectory", "StateDirectory", "RuntimeDirectory"):
        assert svc[key] == ["percept"], key


def test_worker_unit_keys() -> None:
    unit = _parse_unit(WORKER_TEMPLATE)
    svc = unit["Service"]
    assert svc["ExecStart"] == [f"{INSTALLED_BINARY} worker %i --config /etc/percept/percept.toml"]
    assert "DeviceAllow" not in svc, "workers touch no hardware"
    assert "SupplementaryGroups" not in svc, "workers need no device groups"
    families = set(" ".join(svc["RestrictAddressFamilies"]).split())
    assert "AF_CAN" not in families
    assert {"AF_UNIX", "AF_INET", "AF_INET6"} <= families
    # Workers must survive a daemon restart: ordering and Wants= only.
    assert "percept.service" in " ".join(unit["Unit"].get("Wants", []))
    assert "percept.service" in " ".join(unit["Unit"].get("After", []))
    for key in ("PartOf", "BindsTo", "Requires", "Requisite"):
        assert "percept.service" not in " ".join(unit["Unit"].get(key, [])), key
    # The daemon's RuntimeDirectory= would be removed whenever a worker stops.
    assert svc.get("RuntimeDirectory") != ["percept"]


# The workers' sandbox: the recorder, a bus client touching no hardware, keeps all of it.
SANDBOX_KEYS = (
    "DynamicUser", "ConfigurationDirectory", "UMask", "DevicePolicy", "RestrictAddressFamilies",
    "ProtectHome", "PrivateTmp", "NoNewPrivileges", "CapabilityBoundingSet", "AmbientCapabilities",
    "ProtectKernelTunables", "ProtectKernelModules", "ProtectKernelLogs", "ProtectControlGroups",
    "ProtectClock", "ProtectHostname", "ProtectProc", "RestrictNamespaces", "LockPersonality",
    "RestrictRealtime", "SystemCallArchitectures",
)  # fmt: skip


def test_recorder_unit_keys() -> None:
    unit = _parse_unit(RECORD_UNIT)
    worker = _parse_unit(WORKER_TEMPLATE)
    svc = unit["Service"]
    for key in SANDBOX_KEYS:
        assert svc.get(key) == worker["Service"].get(key), key
    assert "DeviceAllow" not in svc, "the recorder touches no hardware"
    assert "SupplementaryGroups" not in svc, "the recorder needs no device groups"
    assert not _is_true(_last(unit, "Service", "PrivateDevices"))
    assert not _is_true(_last(unit, "Service", "PrivateNetwork"))
    assert "MemoryDenyWriteExecute" not in svc
    assert "PYTHONUNBUFFERED=1" in svc.get("Environment", [])
    # The daemon's dynamic user, so that both may own /var/lib/percept (a user of its own
    # would have systemd chown the daemon's StateDirectory at every start).
    assert _last(unit, "Service", "User") == "percept"
    assert svc["StateDirectory"] == ["percept"]
    # The daemon's RuntimeDirectory= would be removed whenever the recorder stops.
    assert svc.get("RuntimeDirectory") != ["percept"]
    # percept record sends no READY=1 / WATCHDOG=1: Type=notify would time out
    assert _last(unit, "Service", "Type") == "exec"
    assert "WatchdogSec" not in svc
    assert _last(unit, "Service", "Restart") == "on-failure"
    # exit 1 (e.g. --min-free reached) would restart into an empty bag every RestartSec
    assert {"1", "2"} <= set(" ".join(svc.get("RestartPreventExitStatus", [])).split())
    # Records the daemon: needs it, starts after it, stops and restarts with it.
    for key in ("Requires", "After", "PartOf"):
        assert "percept.service" in " ".join(unit["Unit"].get(key, [])).split(), key
    assert _last(unit, "Install", "WantedBy") == "percept.service"


def _record_argv(tmp_path: Path) -> list[str]:
    """The arguments the recorder unit's ExecStart passes to ``percept record``, found by
    running its shell command with a stand-in that prints its arguments."""
    (exec_start,) = _parse_unit(RECORD_UNIT)["Service"]["ExecStart"]
    assert INSTALLED_BINARY in exec_start
    stand_in = tmp_path / "percept"
    stand_in.write_text("#!/bin/sh\nprintf '%s\\n' \"$@\"\n", encoding="utf-8")
    stand_in.chmod(0o755)
    # A lone % is a specifier systemd resolves (%Y: the unit's directory, %H: the host name,
    # ...) and a lone $NAME a variable it substitutes: the shell must get %% and $$ as % and $.
    assert "%" not in exec_start.replace("%%", ""), exec_start
    assert "$" not in exec_start.replace("$$", ""), exec_start
    # systemd's escapes, then its (here: shell-like) quoting
    command = exec_start.replace(INSTALLED_BINARY, str(stand_in))
    argv = shlex.split(command.replace("%%", "%").replace("$$", "$"))
    assert argv[:2] == ["/bin/sh", "-c"] and len(argv) == 3, argv
    result = subprocess.run(argv, capture_output=True, text=True, timeout=30, check=True)
    return result.stdout.splitlines()


def test_recorder_command_line(tmp_path: Path) -> None:
    from percept.cli import build_parser

    argv = _record_argv(tmp_path)
    assert argv[0] == "record", argv
    args = build_parser().parse_args(argv)
    # a new directory per start, named after the start time (UTC)
    assert re.fullmatch(r"/var/lib/percept/recordings/\d{8}T\d{6}Z", args.outdir), args.outdir
    assert args.keyexprs == []  # the whole bus: <prefix>/**
    assert args.config == "/etc/percept/percept.toml"
    # split, so no bag grows without bound; stop before the disk is full
    assert args.max_bytes is not None and 0 < args.max_bytes <= 4_000_000_000
    assert args.max_duration is not None and 0 < args.max_duration <= 3600
    assert args.min_free >= 1024
    assert args.duration is None  # until stopped
