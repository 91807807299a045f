"""Real ArduPilot SITL binaries as vehicles of a MAVLink run (``ardupilot = {...}`` in a
vehicle table; docs/flight.md).

ArduPilot SITL is not on PyPI: build it once from source (``./waf configure --board sitl``,
``./waf plane rover``) and point uavform at it with ``UAVFORM_ARDUPILOT_BIN`` (the directory
of ``arduplane`` / ``ardurover``, ``build/sitl/bin``) and ``UAVFORM_ARDUPILOT_DEFAULTS`` (the
directory of ``plane.parm`` / ``rover.parm``, ``Tools/autotest/models``), or name the files
in the table.  Each vehicle is spawned in its own working directory (its eeprom and logs),
listening on loopback TCP 5760 + 10·I for its instance I (the first free one), with its home
at its initial position and heading, its parameters wiped to the defaults file; it dies with
this process (PR_SET_PDEATHSIG) and is stopped with the run.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
from pathlib import Path

from uavform.app.sitl_process import ChildProcess
from uavform.errors import InvalidValueError
from uavform.scenario import VehicleSpec

ENV_BIN = "UAVFORM_ARDUPILOT_BIN"
ENV_DEFAULTS = "UAVFORM_ARDUPILOT_DEFAULTS"
#: ArduPilot SITL's SERIAL0 (the GCS port) is TCP 5760 + 10·instance
BASE_TCP_PORT = 5760
_MODEL = {"arduplane": "plane", "ardurover": "rover"}
_PARM = {"arduplane": "plane.parm", "ardurover": "rover.parm"}
#: where sim_vehicle.py takes each firmware's defaults (Tools/autotest/pysim/vehicleinfo.py):
#: plane.parm is in models/, rover.parm in default_params/ (models/' sibling)
_PARM_DIRS = (".", "../default_params")


def resolve_binary(v: VehicleSpec) -> Path:
    """The SITL binary of vehicle ``v`` (InvalidValueError naming the key or variable)."""
    spec = v.ardupilot
    assert spec is not None
    field = f"vehicles.{v.id}.ardupilot.binary"
    if spec.binary:
        path = Path(spec.binary).expanduser()
    elif os.environ.get(ENV_BIN):
        path = Path(os.environ[ENV_BIN]).expanduser() / spec.firmware
        field = ENV_BIN
    else:
        raise InvalidValueError(
            field, "(unset)",
            f"the path of an ArduPilot SITL {spec.firmware} binary, or {ENV_BIN} set to the "
            "directory holding it (ArduPilot's build/sitl/bin; docs/flight.md)",
        )  # fmt: skip
    if not (path.is_file() and os.access(path, os.X_OK)):
        raise InvalidValueError(field, str(path), f"an executable ArduPilot SITL {spec.firmware}")
    return path


def resolve_defaults(v: VehicleSpec) -> Path:
    spec = v.ardupilot
    assert spec is not None
    field = f"vehicles.{v.id}.ardupilot.defaults"
    if spec.defaults:
        path = Path(spec.defaults).expanduser()
    elif os.environ.get(ENV_DEFAULTS):
        base = Path(os.environ[ENV_DEFAULTS]).expanduser()
        tried = [base / d / _PARM[spec.firmware] for d in _PARM_DIRS]
        path = next((p for p in tried if p.is_file()), tried[0])
        field = ENV_DEFAULTS
        if not path.is_file():
            raise InvalidValueError(
                field, str(base),
                f"a directory holding {_PARM[spec.firmware]}, or a sibling default_params/ "
                f"that does (tried {', '.join(map(str, tried))})",
            )  # fmt: skip
    else:
        raise InvalidValueError(
            field, "(unset)",
            f"an ArduPilot defaults file ({_PARM[spec.firmware]}), or {ENV_DEFAULTS} set to "
            "the directory holding it (ArduPilot's Tools/autotest/models)",
        )  # fmt: skip
    if not path.is_file():
        raise InvalidValueError(field, str(path), "an existing parameter file")
    return path


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_instance(taken: set[int], start: int = 0) -> int:
    """The first SITL instance ≥ ``start`` not in ``taken`` whose GCS port is free."""
    for i in range(start, 200):
        if i not in taken and _tcp_free(BASE_TCP_PORT + 10 * i):
            return i
    raise InvalidValueError("ardupilot instance", start, "a free TCP port 5760 + 10·I")


def gcs_url(instance: int) -> str:
    return f"tcp:127.0.0.1:{BASE_TCP_PORT + 10 * instance}"


def ardupilot_argv(
    binary: Path,
    v: VehicleSpec,
    instance: int,
    sysid: int,
    home_lat_lon_alt: tuple[float, float, float],
    speedup: float,
    defaults: Path,
) -> list[str]:
    """The command line of vehicle ``v``'s SITL: its model, instance, home (its initial
    position, heading in degrees), speed-up, defaults (eeprom wiped: the defaults apply)."""
    spec = v.ardupilot
    assert spec is not None
    lat, lon, alt = home_lat_lon_alt
    heading_deg = math.degrees(v.initial.heading_rad) % 360.0
    return [
        str(binary), "--model", _MODEL[spec.firmware], "--speedup", f"{speedup:g}",
        "-I", str(instance), "--home", f"{lat:.7f},{lon:.7f},{alt:.2f},{heading_deg:.1f}",
        "--defaults", str(defaults), "--sysid", str(sysid), "-w",
    ]  # fmt: skip


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class ArdupilotProcess(ChildProcess):
    """One ArduPilot SITL child in its own temporary working directory."""

    what = "ArduPilot SITL"

    def __init__(self, vid: str, argv: list[str]) -> None:
        self.workdir = Path(tempfile.mkdtemp(prefix=f"uavform-ardupilot-{vid}-"))
        self.vid = vid
        self.argv = argv
        self._err = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            argv, cwd=self.workdir, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
            stderr=self._err, start_new_session=True, preexec_fn=_die_with_parent,
        )  # fmt: skip

    def stop(self, timeout_s: float = 0.5) -> int | None:
        """SIGTERM, then SIGKILL; reap it; remove its working directory."""
        rc = self._reap(timeout_s, 3.0)
        self.close()
        shutil.rmtree(self.workdir, ignore_errors=True)
        return rc


__all__ = [
    "ENV_BIN",
    "ENV_DEFAULTS",
    "ArdupilotProcess",
    "ardupilot_argv",
    "free_instance",
    "gcs_url",
    "resolve_binary",
    "resolve_defaults",
]
