"""One JSBSim flight-dynamics model: loaded, placed in the local frame, trimmed, stepped.

Units at the edge: JSBSim speaks feet, ft/s and degrees; everything that leaves this module
is SI and radians.  Positions: JSBSim integrates on the WGS-84 ellipsoid; the local frame
is the tangent-plane NED about the fleet's home (``north_m``, ``east_m``) with ``alt_m`` =
height above home (the frame of :class:`~uavform.types.VehicleState`).  The initial
position is placed with pymap3d; the per-step geodetic → local conversion is the same
WGS-84 algebra evaluated with precomputed home terms (a pymap3d call per step would cost
more than the FDM step; tests check both agree to < 1 mm).
"""

from __future__ import annotations

import atexit
import contextlib
import functools
import math
import os
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import jsbsim
import pymap3d

from sim.jsbsim.autopilot import AirframeSample, AutopilotGains, Demands, Surfaces
from uavform.errors import InvalidValueError
from uavform.types import GeoPoint, require_finite

FT_M = 0.3048
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


class TrimError(InvalidValueError):
    """The FDM could not be trimmed at the requested flight condition."""


class Turbulence(Enum):
    """JSBSim's MIL-F-8785C (Dryden) turbulence, by intensity (wind at 20 ft AGL and the
    probability-of-exceedance index of the standard)."""

    NONE = "none"
    LIGHT = "light"
    MODERATE = "moderate"
    SEVERE = "severe"


#: intensity → (wind speed at 20 ft AGL, m/s; probability-of-exceedance index)
_TURBULENCE = {
    Turbulence.LIGHT: (7.7, 3),  # 15 kt
    Turbulence.MODERATE: (15.4, 4),  # 30 kt
    Turbulence.SEVERE: (23.2, 6),  # 45 kt
}


@dataclass(frozen=True, slots=True)
class Wind:
    """Steady wind (the velocity of the air, NED, m/s) and turbulence."""

    north_mps: float = 0.0
    east_mps: float = 0.0
    down_mps: float = 0.0
    turbulence: Turbulence = Turbulence.NONE
    seed: int = 0

    def __post_init__(self) -> None:
        require_finite(self)
        if math.hypot(self.north_mps, self.east_mps, self.down_mps) > 30.0:
            raise InvalidValueError(
                "wind", (self.north_mps, self.east_mps, self.down_mps), "a wind of at most 30 m/s"
            )
        if not 0 <= self.seed < 2**31:
            raise InvalidValueError("wind.seed", self.seed, "an integer in [0, 2^31)")


CALM = Wind()


@contextlib.contextmanager
def _native_stdout_to_stderr() -> Iterator[None]:
    """JSBSim's C++ banner goes to stderr while a model loads: stdout carries results."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 (an embedded interpreter)
        yield
        return
    os.dup2(2, 1)
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


@functools.cache
def available_aircraft() -> tuple[str, ...]:
    """The aircraft the installed JSBSim bundles (listed once a process: ≈ 1 ms of
    directory reads, paid by every aircraft loaded before)."""
    root = os.path.join(jsbsim.get_default_root_dir(), "aircraft")
    return tuple(
        sorted(d for d in os.listdir(root) if os.path.isfile(os.path.join(root, d, d + ".xml")))
    )


class _Geodesy:
    """WGS-84 geodetic → tangent-plane (north, east) about home, fast scalar form."""

    __slots__ = ("_r", "_x0")

    def __init__(self, home: GeoPoint) -> None:
        lat0, lon0 = math.radians(home.lat_deg), math.radians(home.lon_deg)
        self._x0 = _ecef(lat0, lon0, home.alt_amsl_m)
        sl, cl, so, co = math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)
        self._r = ((-sl * co, -sl * so, cl), (-so, co, 0.0))

    def north_east(self, lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float]:
        x, y, z = _ecef(lat_rad, lon_rad, alt_m)
        x0, y0, z0 = self._x0
        dx, dy, dz = x - x0, y - y0, z - z0
        (a, b, c), (d, e, f) = self._r
        return a * dx + b * dy + c * dz, d * dx + e * dy + f * dz


def _ecef(lat: float, lon: float, alt: float) -> tuple[float, float, float]:
    s = math.sin(lat)
    n = _WGS84_A / math.sqrt(1.0 - _WGS84_E2 * s * s)
    c = math.cos(lat)
    return ((n + alt) * c * math.cos(lon), (n + alt) * c * math.sin(lon),
            (n * (1.0 - _WGS84_E2) + alt) * s)  # fmt: skip


#: the inner loops of our autopilot as a JSBSim system (HoldAutopilotLaw.inner in XML)
AUTOPILOT_SYSTEM = Path(__file__).with_name("uavform_autopilot.xml")


#: FCS components of a bundled aircraft's systems whose outputs nothing reads (only FGFCS's
#: own bookkeeping: the normalised surface positions, the right aileron its aerodynamics
#: never use), by system file: the private copy drops them (≈ 4 % of an FDM step)
UNREAD_COMPONENTS: dict[str, dict[str, tuple[str, ...]]] = {
    "J3Cub": {
        "Systems/Conventional Controls.xml": (
            "Elevator Normalization",
            "Right Aileron Control",
            "Left Aileron Normalization",
            "Right Aileron Normalization",
            "Rudder Normalization",
        ),
    },
}

#: (aircraft, as bundled) → this process's private aircraft directory
_AUGMENTED: dict[tuple[str, bool], str] = {}


def _aircraft_root_with_autopilot(aircraft: str, as_bundled: bool = False) -> str:
    """A private aircraft directory (this process's, removed at its exit) holding a copy of
    the bundled model with :data:`AUTOPILOT_SYSTEM` loaded before the model's own systems,
    so that its surface commands reach the model's control laws in the same FDM step.

    The copy drops what a lockstep aircraft's flight never reads, each proved to change
    nothing (the same trajectory to the bit, tests/sim/test_jsbsim.py):

    - the ground contacts (gear, wing tips): a lockstep aircraft only flies — it starts in
      the air (≥ 30 m, trimmed airborne) and a crash ends its run the period its height
      above ground reaches 0 (:class:`~sim.jsbsim.vehicle.JsbsimVehicle`); airborne they
      add no force but cost ≈ 1.35 µs of each ≈ 10 µs FDM step, for the ground query of
      every contact point;
    - the FCS components of :data:`UNREAD_COMPONENTS` (outputs only FGFCS stores).

    (The SITL plant flies the bundled model.)  ``as_bundled``: keep both (the test that
    they change nothing)."""
    key = (aircraft, as_bundled)
    root = _AUGMENTED.get(key)
    if root is not None and os.path.isfile(os.path.join(root, aircraft, f"{aircraft}.xml")):
        return root
    src = Path(jsbsim.get_default_root_dir()) / "aircraft" / aircraft
    root = tempfile.mkdtemp(prefix="uavform-jsbsim-")
    owner = os.getpid()  # a forked child inherits the handler: only the creator removes it
    atexit.register(lambda: os.getpid() == owner and shutil.rmtree(root, True))
    dst = Path(root) / aircraft
    shutil.copytree(src, dst)
    shutil.copyfile(AUTOPILOT_SYSTEM, dst / AUTOPILOT_SYSTEM.name)
    tree = ET.parse(src / f"{aircraft}.xml")
    top = tree.getroot()
    first = next(
        (i for i, el in enumerate(top) if el.tag in ("system", "flight_control", "autopilot")),
        len(top),
    )
    top.insert(first, ET.Element("system", file=AUTOPILOT_SYSTEM.name))
    if not as_bundled:
        for ground in top.iter("ground_reactions"):
            for contact in ground.findall("contact"):
                ground.remove(contact)
        for rel, names in UNREAD_COMPONENTS.get(aircraft, {}).items():
            _drop_components(dst / rel, names)
    tree.write(dst / f"{aircraft}.xml", encoding="utf-8", xml_declaration=True)
    _AUGMENTED[key] = root
    return root


def _drop_components(path: Path, names: tuple[str, ...]) -> None:
    """Remove the named components from the channels of the system file ``path``."""
    tree = ET.parse(path)
    found = set()
    for channel in tree.getroot().iter("channel"):
        for component in list(channel):
            if component.get("name") in names:
                channel.remove(component)
                found.add(component.get("name"))
    if found != set(names):  # a changed bundle: refuse to guess
        raise InvalidValueError("aircraft system", str(path), f"components {sorted(names)}")
    tree.write(path, encoding="utf-8", xml_declaration=True)


#: the inner-loop gains, as the system's properties
_GAIN_PROPERTIES = {
    "bank_p_per_rad": "uavform/gain/bank-p",
    "bank_i_per_rad_s": "uavform/gain/bank-i",
    "roll_rate_d_per_rad_s": "uavform/gain/roll-rate-d",
    "pitch_p_per_rad": "uavform/gain/pitch-p",
    "pitch_i_per_rad_s": "uavform/gain/pitch-i",
    "pitch_rate_d_per_rad_s": "uavform/gain/pitch-rate-d",
    "sideslip_p_per_rad": "uavform/gain/sideslip-p",
    "sideslip_i_per_rad_s": "uavform/gain/sideslip-i",
    "yaw_damper_per_rad_s": "uavform/gain/yaw-damper",
}
_DEMANDS = (
    "uavform/bank-demand-rad",
    "uavform/pitch-demand-rad",
    "fcs/throttle-cmd-norm",
    "uavform/turn-rate-demand-rad_sec",
)


@dataclass(frozen=True, slots=True)
class Trim:
    """The trimmed flight condition the autopilot starts from."""

    throttle: float
    pitch_rad: float
    elevator: float
    alpha_rad: float


_SAMPLE = {
    "vt": "velocities/vt-fps",
    "vn": "velocities/v-north-fps",
    "ve": "velocities/v-east-fps",
    "vd": "velocities/v-down-fps",
    "lat": "position/lat-geod-rad",
    "lon": "position/long-gc-rad",
    "alt": "position/geod-alt-ft",
    "agl": "position/h-agl-ft",
    "phi": "attitude/phi-rad",
    "theta": "attitude/theta-rad",
    "psi": "attitude/psi-rad",
    "p": "velocities/p-rad_sec",
    "q": "velocities/q-rad_sec",
    "r": "velocities/r-rad_sec",
    "psidot": "velocities/psidot-rad_sec",
    "beta": "aero/beta-rad",
    "alpha": "aero/alpha-rad",
}
_COMMANDS = {
    "aileron": "fcs/aileron-cmd-norm",
    "elevator": "fcs/elevator-cmd-norm",
    "rudder": "fcs/rudder-cmd-norm",
    "throttle": "fcs/throttle-cmd-norm",
}


class JsbsimAircraft:
    """A JSBSim FDM at ``dt_s`` about ``home``; ``initialise`` places and trims it.

    With ``inner_loops`` the model carries our autopilot's inner loops as a JSBSim system
    (:data:`AUTOPILOT_SYSTEM`, evaluated in C++ at every FDM step): after :meth:`engage`,
    :meth:`demand` sets what they fly (bank, pitch, throttle, turn rate) and the surfaces
    are theirs; without, :meth:`command` sets the surfaces."""

    def __init__(
        self,
        aircraft: str,
        dt_s: float,
        home: GeoPoint,
        wind: Wind = CALM,
        inner_loops: bool = False,
    ) -> None:
        if aircraft not in available_aircraft():
            raise InvalidValueError(
                "aircraft",
                aircraft,
                "an aircraft JSBSim bundles: " + ", ".join(available_aircraft()),
            )
        if not (math.isfinite(dt_s) and 0.0 < dt_s <= 0.01 + 1e-12):
            raise InvalidValueError("fdm_dt_s", dt_s, "in (0, 0.01] s (an FDM rate ≥ 100 Hz)")
        self.aircraft = aircraft
        self.dt_s = dt_s
        self.home = home
        self.wind = wind
        self.inner_loops = inner_loops
        self._geo = _Geodesy(home)
        with _native_stdout_to_stderr():
            fdm = jsbsim.FGFDMExec(None)
            fdm.set_debug_level(0)
            fdm.disable_output()
            # before the load: system components take their time step when they are built
            fdm.set_dt(dt_s)
            if inner_loops:
                fdm.set_aircraft_path(_aircraft_root_with_autopilot(aircraft))
            loaded = fdm.load_model(aircraft)
        if not loaded:
            raise InvalidValueError("aircraft", aircraft, "a model JSBSim can load")
        self.fdm = fdm
        pm = fdm.get_property_manager()
        self._n = {k: pm.get_node(v, False) for k, v in _SAMPLE.items()}
        self._c = {k: pm.get_node(v, False) for k, v in _COMMANDS.items()}
        self._read = tuple(self._n[k].get_double_value for k in _SAMPLE)
        self._set = tuple(self._c[k].set_double_value for k in _COMMANDS)
        self._get = tuple(self._c[k].get_double_value for k in _COMMANDS)
        if inner_loops:
            self._demand = tuple(pm.get_node(p, False).set_double_value for p in _DEMANDS)
        #: one FDM step of ``dt_s`` (JSBSim's bound method: what :meth:`run` calls, for
        #: the loops that step many times)
        self.fdm_run = self._run = fdm.run
        self.trim: Trim | None = None

    def initialise(
        self, north_m: float, east_m: float, alt_m: float, heading_rad: float, airspeed_mps: float
    ) -> Trim:
        """Place the aircraft (local frame), wings level at ``airspeed_mps``, trim it.

        Raises :class:`TrimError` when JSBSim cannot trim there (e.g. below the stall)."""
        f = self.fdm
        h = self.home
        lat, lon, alt_amsl = pymap3d.ned2geodetic(
            north_m, east_m, -alt_m, h.lat_deg, h.lon_deg, h.alt_amsl_m
        )
        alt_amsl = h.alt_amsl_m + alt_m  # height above home, not the tangent plane's up
        f["ic/lat-geod-deg"] = float(lat)
        f["ic/long-gc-deg"] = float(lon)
        f["ic/terrain-elevation-ft"] = h.alt_amsl_m / FT_M
        f["ic/h-sl-ft"] = alt_amsl / FT_M
        f["ic/psi-true-deg"] = math.degrees(heading_rad)
        f["ic/vt-fps"] = airspeed_mps / FT_M
        f["ic/gamma-deg"] = 0.0
        f["ic/phi-deg"] = 0.0
        w = self.wind
        f["propulsion/set-running"] = -1
        if not f.run_ic():
            raise TrimError("initial", (north_m, east_m, alt_m), "a state JSBSim can initialise")
        try:
            f["simulation/do_simple_trim"] = 1  # full longitudinal + lateral trim
        except jsbsim.TrimFailureError:
            raise TrimError(
                "initial.speed_mps",
                airspeed_mps,
                f"a speed the {self.aircraft} can be trimmed at in level flight "
                "(above its stall speed, within its power)",
            ) from None
        # the air moves from here on (the initial conditions and the trim reset it): the
        # aircraft keeps its airspeed and heading, its ground velocity takes the wind
        f["atmosphere/wind-north-fps"] = w.north_mps / FT_M
        f["atmosphere/wind-east-fps"] = w.east_mps / FT_M
        f["atmosphere/wind-down-fps"] = w.down_mps / FT_M
        if w.turbulence is not Turbulence.NONE:
            speed, index = _TURBULENCE[w.turbulence]
            # JSBSim's generator (a linear congruential engine) takes seed 0 as 1: shifted
            # by one, seeds 0 and 1 (a leader and its follower) fly different gusts
            f["simulation/randomseed"] = w.seed % (2**31 - 1) + 1
            f["atmosphere/turb-type"] = 3  # MIL-F-8785C Dryden
            f["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = speed / FT_M
            f["atmosphere/turbulence/milspec/severity"] = index
        self.trim = Trim(
            f["fcs/throttle-cmd-norm"],
            f["attitude/theta-rad"],
            f["fcs/elevator-cmd-norm"] + f["fcs/pitch-trim-cmd-norm"],
            f["aero/alpha-rad"],
        )
        # our autopilot flies the surfaces from here: the trim offset moves into its state
        f["fcs/pitch-trim-cmd-norm"] = 0.0
        self.command(Surfaces(f["fcs/aileron-cmd-norm"], self.trim.elevator,
                              f["fcs/rudder-cmd-norm"], self.trim.throttle))  # fmt: skip
        return self.trim

    def engage(self, gains: AutopilotGains, bank_slew_rad_s: float) -> None:
        """Hand the surfaces to the inner-loop system (after :meth:`initialise`): its gains,
        the trimmed elevator, integrators at zero."""
        if not self.inner_loops or self.trim is None:
            raise InvalidValueError("inner_loops", self.inner_loops, "true, after initialise()")
        f = self.fdm
        for name, prop in _GAIN_PROPERTIES.items():
            f[prop] = getattr(gains, name)
        f["uavform/gain/bank-slew-rad_sec"] = bank_slew_rad_s
        f["uavform/elevator-trim-norm"] = self.trim.elevator
        for axis in ("roll", "pitch", "yaw"):
            f[f"uavform/{axis}/integrator/initial-integrator-value"] = 0.0
        f["uavform/engaged"] = 1.0

    def demand(self, d: Demands) -> None:
        """What the inner-loop system flies from the next FDM step on."""
        b, p, t, w = self._demand
        b(d.bank_rad)
        p(d.pitch_rad)
        t(d.throttle)
        w(d.turn_rate_rad_s)

    def surfaces(self) -> tuple[float, float, float, float]:
        """(aileron, elevator, rudder, throttle) commanded now."""
        aileron, elevator, rudder, throttle = self._get  # (the reads written out: no loop)
        return aileron(), elevator(), rudder(), throttle()

    def command(self, s: Surfaces) -> None:
        a, e, r, t = self._set
        a(s.aileron)
        e(s.elevator)
        r(s.rudder)
        t(s.throttle)

    def run(self) -> None:
        """One FDM step of ``dt_s``."""
        self._run()

    def raw(self) -> tuple[float, ...]:
        """The sampled properties, in the order of ``_SAMPLE`` (JSBSim units).  (The 17
        reads written out: a comprehension over them costs as much again, every period.)"""
        vt, vn, ve, vd, lat, lon, alt, agl, phi, theta, psi, p, q, r, psidot, beta, alpha = (
            self._read
        )
        return (
            vt(), vn(), ve(), vd(), lat(), lon(), alt(), agl(), phi(), theta(), psi(), p(),
            q(), r(), psidot(), beta(), alpha(),
        )  # fmt: skip

    @staticmethod
    def airframe_sample(
        raw: tuple[float, ...], home_alt_amsl_m: float, course_rate_rad_s: float | None = None
    ) -> AirframeSample:
        """The autopilot's sensors; with ``course_rate_rad_s`` also the GNSS ground speed
        and course rate (a ground-referenced autopilot)."""
        vt, vn, ve, vd, _lat, _lon, alt, _agl, phi, theta, _psi, p, q, r, psidot, beta, _a = raw
        gs = math.hypot(vn, ve) * FT_M if course_rate_rad_s is not None else None
        return AirframeSample(
            vt * FT_M, alt * FT_M - home_alt_amsl_m, -vd * FT_M,
            phi, theta, p, q, r, psidot, beta, gs, course_rate_rad_s,
        )  # fmt: skip

    def local(self, raw: tuple[float, ...]) -> tuple[float, float, float, float, float, float]:
        """(north_m, east_m, alt_m above home, v_north, v_east, v_down in m/s)."""
        alt_m = raw[6] * FT_M
        n, e = self._geo.north_east(raw[4], raw[5], alt_m)
        return n, e, alt_m - self.home.alt_amsl_m, raw[1] * FT_M, raw[2] * FT_M, raw[3] * FT_M

    def height_agl_m(self) -> float:
        return self._n["agl"].get_double_value() * FT_M
