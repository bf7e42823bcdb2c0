"""The service's typed configuration, loaded from a TOML file: by default the shipped
``service.toml`` (``configs/service.toml`` in the source tree, the package data
``service.configs`` in the wheel, found through ``importlib.resources``).

Precedence (python-can's ``util.load_config`` order): command-line arguments (``--set
SECTION.KEY=VALUE``), then the environment (``UAVBRAKE_CONFIG`` names the file), then the
shipped file. Every field is set in the shipped file, the one place the default values live;
the dataclasses have no defaults but for optional keys added later (``[loop] step_on``,
``[can] command_validity_s``, the ``[sensors]`` table and its keys), whose default is the
behaviour of a file that does not name them.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from protocols import can_codec as cc
from protocols.errors import ConfigError
from service.core.brake_modes import ModeConfig
from service.core.controllers import DEFAULT_GAINS_FILE
from service.core.controllers.base import NominalModel, SlipReference
from service.core.freshness import WHEEL_SPEED_SOURCES, StalenessLimits, stale_after_s
from service.core.pipeline import PipelineConfig
from service.core.resources import config_file
from service.core.typed_toml import Bound, build, parse_toml_value, read_toml, table

DEFAULT_CONFIG = config_file("service.toml")
STEP_ON = ("schedule", "ema_status")
"""The values of ``[loop] step_on``."""
T = TypeVar("T")


@dataclass(frozen=True, slots=True)
class LoopConfig:
    rate_hz: float
    """Control-loop rate [Hz]; 500 by default, 1000 supported."""
    sched_fifo_priority: int
    """SCHED_FIFO priority 1..99 for the control thread (the receive and log-writer threads
    run one below it); 0 keeps SCHED_OTHER."""
    mlockall: bool
    """Lock all pages in RAM (no page faults mid-landing); needs CAP_IPC_LOCK or root."""
    gc_freeze: bool
    """Freeze the objects alive at start and disable the cyclic GC's automatic runs; a
    collection is then run only while the aircraft is in STANDBY."""
    step_on: str = "schedule"
    """What starts a loop: ``schedule``, every period on absolute deadlines; ``ema_status``,
    a fresh EMA status from every braked wheel (or a timeout of 1.5 periods), read by the
    control thread itself (``service/daemon/status_sync.py``). Optional: a file without it
    runs on the schedule."""
    inject_stall_s: float = 0.0
    """A test of the re-entry after a stall (``uavbrake bench --only demo --stall-ms``): the
    control thread sleeps once for this long [s], ``inject_stall_after_s`` after its first
    loop with a wheel in BRAKING, as a host that does not schedule the service would; on a
    real clock only. 0 (optional, the default): never."""
    inject_stall_after_s: float = 0.0
    """When the injected stall begins [s after the first BRAKING loop]."""
    primary_lock_file: str = ""
    """The warm standby's lock (``service/daemon/standby.py``): the process that holds an
    exclusive ``flock`` on it commands; another waits on it as the standby. Optional; empty:
    no standby, every process commands (as before)."""


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    name: str
    """Registered controller name."""
    slip_reference: str
    """``fixed:VALUE`` or ``auto``."""
    gains_file: str
    """Gains TOML: empty for the shipped ``controllers.toml``; a relative path is resolved
    from the directory of the config file that names it (``ServiceConfig.gains_path``)."""


@dataclass(frozen=True, slots=True)
class MavlinkConfig:
    connection: str
    """pymavlink connection string to the autopilot/router: ``udpin:127.0.0.1:14550``,
    ``/dev/ttyS1,921600``, ``tcp:host:5760``."""
    gcs_connection: str
    """Optional second endpoint for a ground station (empty: none)."""
    system_id: int
    """Our MAVLink system id (the aircraft's)."""
    component_id: int
    """Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)."""
    brake_status_rate_hz: float
    """BRAKE_STATUS rate [Hz]."""
    signing_key_file: str
    """File holding the 32-byte signing key (raw or 64 hex chars); empty: no signing. It must
    be readable by the service user only (mode 0600 or stricter)."""
    signing_timestamp_file: str
    """File that keeps the outgoing signing timestamp across restarts (``service/daemon/
    signing_store.py``), an absolute path (systemd runs the service in /); empty: each start
    signs from the wall clock, which reuses timestamps when the clock starts behind the last
    run's (no real-time clock). Used only with a key."""
    max_ground_speed_age_s: float
    """Ground speed older than this is stale [s]; the reference speed then coasts on the
    accelerometer until ``ground_speed_coast_s``."""
    ground_speed_coast_s: float
    """After this long without ground speed the service releases the brakes (FAULT) [s]."""
    max_wheel_speed_age_s: float
    """Wheel speed older than this is stale [s]; that wheel is released."""
    max_accel_age_s: float
    """Acceleration older than this is stale [s]; it is then taken as 0."""
    max_brake_command_age_s: float
    """No BRAKE_COMMAND for this long: the demand is taken as 0 and the brakes release [s]."""
    param_file: str = ""
    """File that keeps the parameters set over MAVLink across restarts (``service/daemon/
    param_store.py``), an absolute path beside ``signing_timestamp_file``; empty: a set lasts
    until the service stops, and a parameter that needs a restart cannot be set. Optional: a
    file without it stores nothing."""


@dataclass(frozen=True, slots=True)
class CanConfig:
    interface: str
    """python-can interface: socketcan (the aircraft), udp_multicast, unix_dgram (processes on
    one machine without SocketCAN, ``service/runtime/can_unix.py``), virtual (one process)."""
    channel: str
    """python-can channel: vcan0, can0, a udp_multicast group, a unix_dgram directory, a
    virtual bus name."""
    nodes: tuple[int, ...]
    """EMA node id per braked wheel, in wheel order."""
    max_status_age_loops: float
    """EMA status older than this many loop periods is stale; that wheel is released."""
    command_validity_s: float = 0.0
    """How long each EMA command is valid after the EMA received it [s] (EMA_COMMAND
    Validity): 0.004, 0.008 or 0.016, at least two loop periods, so an EMA releases by itself
    when the next command is that late; 0 sends none, and the EMA's own command timeout
    applies. Optional: a file without it sends none."""


@dataclass(frozen=True, slots=True)
class SensorsConfig:
    """``[sensors]``: where wheel speed comes from and the rates the service asks the
    autopilot for (MAV_CMD_SET_MESSAGE_INTERVAL; docs/integration.md). Optional, as is every
    key: a file without it reads wheel speed over MAVLink and asks for nothing."""

    wheel_speed_sources: tuple[str, ...] = ("mavlink",)
    """Wheel-speed sources in order of preference: ``can`` (EMA_STATUS_WHEEL), ``mavlink``
    (WHEEL_DISTANCE); each loop takes the first that is fresh and plausible, per wheel."""
    wheel_speed_rate_hz: float = 0.0
    """WHEEL_DISTANCE rate to ask for [Hz]; 0: ask for none (the autopilot's own rate)."""
    ground_speed_rate_hz: float = 0.0
    """GLOBAL_POSITION_INT rate to ask for [Hz]; 0: none."""
    accel_rate_hz: float = 0.0
    """Rate to ask for of ``accel_message`` [Hz]; 0: none."""
    accel_message: str = "HIGHRES_IMU"
    """The acceleration message to ask for: ``HIGHRES_IMU`` (PX4) or ``SCALED_IMU``
    (ArduPilot)."""
    landed_state_rate_hz: float = 0.0
    """EXTENDED_SYS_STATE rate to ask for [Hz]; 0: none."""
    min_wheel_speed_rate_hz: float = 0.0
    """Arming floor [Hz]: while the wheel speed braked on comes over MAVLink slower than this
    the service refuses to arm (STANDBY, released, a STATUSTEXT says why); 0: no floor."""
    request_retry_s: float = 1.0
    """A SET_MESSAGE_INTERVAL not acknowledged within this is sent again [s]."""
    max_wheel_speed_arrival_age_s: float = 0.0
    """Arming floor on the MAVLink wheel speed's age [s]: while the samples braked on arrive
    older than this (since the instant each stands for, measured by TIMESYNC; the median over
    the last 0.5 s) the service refuses to arm; 0: no bound."""


@dataclass(frozen=True, slots=True)
class TimeSyncConfig:
    """``[timesync]``: MAVLink TIMESYNC with the autopilot, which puts each timestamped sample
    on the service's clock (docs/integration.md "Sample ages"). Optional, as is every key: a
    file without it synchronises at 5 Hz."""

    rate_hz: float = 5.0
    """TIMESYNC requests sent to the autopilot [Hz], once it is heard; 0: none (every age is
    then ``unsynced_age_s``)."""
    unsynced_age_s: float = 0.05
    """The age taken for every timestamped sample while no TIMESYNC answer has come [s]:
    the worst case this aircraft's link is known to hold."""
    stamp_delay_s: float = 0.0
    """Added to every measured age [s]: the processing delay of an autopilot that stamps a
    sample when it sends it, not when it measures it, which TIMESYNC cannot see."""
    answer_timeout_s: float = 5.0
    """No answer this long after the first request (or after the last answer) is said, once,
    in a STATUSTEXT [s]."""


ACCEL_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU")
"""The values of ``[sensors] accel_message``."""


@dataclass(frozen=True, slots=True)
class LogConfig:
    directory: str
    """Where the per-run MCAP files go (created if missing)."""
    max_file_bytes: int
    """A run's file is closed and a new one started past this size [bytes]."""
    chunk_age_s: float
    """Chunks are closed once this old [s]: bounds what a crash loses."""
    fsync_period_s: float
    """fsync period [s]: bounds what a power cut loses."""
    max_total_bytes: int = 0
    """Closed log files are deleted, oldest first, while the directory's log files hold more
    [bytes]; 0: no bound (``service.daemon.retention``)."""
    keep_days: float = 0.0
    """Closed log files last written longer ago are deleted [days]; 0: no bound."""


@dataclass(frozen=True, slots=True)
class ServiceConfig:
    loop: LoopConfig
    controller: ControllerConfig
    mavlink: MavlinkConfig
    can: CanConfig
    log: LogConfig
    pipeline: PipelineConfig
    model: NominalModel
    path: Path
    sensors: SensorsConfig = SensorsConfig()
    """``[sensors]`` (optional table)."""
    timesync: TimeSyncConfig = TimeSyncConfig()
    """``[timesync]`` (optional table)."""
    modes: ModeConfig = ModeConfig()
    """``[modes]``, the brake modes' settings (optional table)."""

    def slip_reference(self) -> SlipReference:
        return SlipReference.parse(self.controller.slip_reference)

    def gains_path(self) -> Path:
        """``[controller] gains_file``: the shipped gains when empty, a relative path from the
        directory of this config file."""
        if not self.controller.gains_file:
            return DEFAULT_GAINS_FILE
        return self.path.parent / Path(self.controller.gains_file).expanduser()


MODEL_BOUNDS = {**{f.name: Bound.POSITIVE for f in dataclasses.fields(NominalModel)},
                "axle_friction_nmps": Bound.NON_NEGATIVE,
                "viscous_damping_nmps": Bound.NON_NEGATIVE,
                "gear_efficiency": Bound.POSITIVE_FRACTION}
"""``[model]``, the controller's model of the aircraft: every value a physical size or rate."""


def _section(cls: type[T], data: dict[str, Any], name: str, path: Path,
             bounds: Mapping[str, Bound | None] | None = None) -> T:
    """The table ``[name]`` as ``cls``: every key of ``cls`` and no other, each value of its
    field's type, every number finite and >= 0 (unless ``bounds`` says otherwise)."""
    return build(cls, table(data, name, str(path)), f"{path} [{name}]", bounds)


def override(cfg: ServiceConfig, **sections: dict[str, Any]) -> ServiceConfig:
    """A copy of ``cfg`` with fields of its sections replaced, for code and tests:
    ``override(cfg, can={"channel": "can1"})``. Unchecked: users go through ``--set``."""
    changes = {name: dataclasses.replace(getattr(cfg, name), **fields)
               for name, fields in sections.items() if fields}
    return dataclasses.replace(cfg, **changes)


SECTIONS = ("loop", "controller", "mavlink", "can", "log", "pipeline", "model", "sensors",
            "timesync", "modes")
"""The tables of the service TOML, in file order."""


def parse_setting(item: str) -> tuple[str, str, Any]:
    """``SECTION.KEY=VALUE`` -> (section, key, value). VALUE is read as a TOML value
    (``500``, ``true``, ``[1, 2]``, ``"can1"``); anything that is not one is a string, so
    ``can.channel=can1`` works unquoted."""
    key, sep, raw = item.partition("=")
    section, dot, name = key.strip().partition(".")
    if not sep or not dot or not name:
        raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. can.channel=can1")
    if section not in SECTIONS:
        raise ConfigError(f"--set {item!r}: unknown table [{section}]; known: "
                          f"{', '.join(SECTIONS)}")
    return section, name, parse_toml_value(raw)


def load_service_config(path: str | Path | None = None,
                        settings: list[str] | tuple[str, ...] = ()) -> ServiceConfig:
    """Load and check the service configuration (argument, then $UAVBRAKE_CONFIG, then the
    shipped ``service.toml``, ``DEFAULT_CONFIG``), with ``settings`` (``SECTION.KEY=VALUE``, see
    ``parse_setting``) applied over the file's values before the checks, so a setting is
    checked exactly like the file: an unknown key or a wrong type names the setting."""
    p = Path(path or os.environ.get("UAVBRAKE_CONFIG") or DEFAULT_CONFIG)
    data = read_toml(p, "config")
    for item in settings:
        section, name, value = parse_setting(item)
        values = data.get(section)
        if not isinstance(values, dict) or name not in values:
            known = ", ".join(sorted(values)) if isinstance(values, dict) else "none"
            raise ConfigError(f"--set {item!r}: {p} [{section}] has no key {name!r}; "
                              f"known: {known}")
        old = values[name]
        numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (old, value))
        if type(value) is not type(old) and not numbers:
            raise ConfigError(f"--set {item!r}: expected a {type(old).__name__} like the "
                              f"file's {old!r}")
        values[name] = value
    cfg = ServiceConfig(
        loop=_section(LoopConfig, data, "loop", p),
        controller=_section(ControllerConfig, data, "controller", p),
        mavlink=_section(MavlinkConfig, data, "mavlink", p),
        can=_section(CanConfig, data, "can", p),
        log=_section(LogConfig, data, "log", p),
        pipeline=PipelineConfig.from_table(table(data, "pipeline", str(p)), p),
        model=_section(NominalModel, data, "model", p, MODEL_BOUNDS),
        path=p,
        sensors=_section(SensorsConfig, data, "sensors", p) if "sensors" in data
        else SensorsConfig(),
        timesync=_section(TimeSyncConfig, data, "timesync", p) if "timesync" in data
        else TimeSyncConfig(),
        modes=ModeConfig.from_table(table(data, "modes", str(p)), f"{p} [modes]")
        if "modes" in data
        else ModeConfig(),
    )
    check_service_config(cfg)
    return cfg


def check_service_config(cfg: ServiceConfig) -> None:
    """The checks across keys and tables that the types cannot make; ConfigError names the
    file and the key. Also for a config changed by stored parameters
    (``service.daemon.param_table``)."""
    p = cfg.path
    if not 50.0 <= cfg.loop.rate_hz <= 2000.0:
        raise ConfigError(f"{p} [loop] rate_hz = {cfg.loop.rate_hz:g}: must lie in 50..2000")
    if cfg.loop.step_on not in STEP_ON:
        raise ConfigError(f"{p} [loop] step_on = {cfg.loop.step_on!r}: must be one of "
                          f"{', '.join(repr(v) for v in STEP_ON)}")
    if not 0 <= cfg.loop.sched_fifo_priority <= 99:
        raise ConfigError(f"{p} [loop] sched_fifo_priority must lie in 0..99")
    if len(cfg.can.nodes) != cfg.model.braked_wheels:
        raise ConfigError(f"{p} [can] nodes {list(cfg.can.nodes)}: need one node per braked "
                          f"wheel ({cfg.model.braked_wheels})")
    validity_s = cfg.can.command_validity_s
    if validity_s not in cc.COMMAND_VALIDITIES_S or 0.0 < validity_s < 2.0 / cfg.loop.rate_hz:
        raise ConfigError(f"{p} [can] command_validity_s = {validity_s!r}: must be 0 (none) or "
                          f"one of {', '.join(f'{v:g}' for v in cc.COMMAND_VALIDITIES_S[1:])} "
                          f"and at least two loop periods ({2e3 / cfg.loop.rate_hz:g} ms)")
    sources = cfg.sensors.wheel_speed_sources
    if not sources or len(set(sources)) != len(sources) or \
            any(s not in WHEEL_SPEED_SOURCES for s in sources):
        raise ConfigError(f"{p} [sensors] wheel_speed_sources = {list(sources)!r}: must be "
                          f"one or both of {', '.join(repr(s) for s in WHEEL_SPEED_SOURCES)}, "
                          f"each once")
    if cfg.sensors.accel_message not in ACCEL_MESSAGES:
        raise ConfigError(f"{p} [sensors] accel_message = {cfg.sensors.accel_message!r}: must "
                          f"be one of {', '.join(repr(m) for m in ACCEL_MESSAGES)}")
    if cfg.sensors.request_retry_s <= 0.0:
        raise ConfigError(f"{p} [sensors] request_retry_s must be > 0")
    if not 0.0 <= cfg.timesync.rate_hz <= 50.0:
        raise ConfigError(f"{p} [timesync] rate_hz = {cfg.timesync.rate_hz:g}: must lie in "
                          f"0..50 (0: no TIMESYNC)")
    if cfg.timesync.answer_timeout_s <= 0.0:
        raise ConfigError(f"{p} [timesync] answer_timeout_s must be > 0")
    cfg.slip_reference()  # parse now: a bad value is a config error at start


def staleness_limits(cfg: ServiceConfig) -> StalenessLimits:
    """The age limits of ``cfg``: each stream's configured limit, widened to
    ``STALE_PERIODS`` of the rate ``[sensors]`` asks for (``freshness.stale_after_s``)."""
    m, s = cfg.mavlink, cfg.sensors
    return StalenessLimits(
        wheel_speed_s=stale_after_s(m.max_wheel_speed_age_s, s.wheel_speed_rate_hz),
        ema_status_s=cfg.can.max_status_age_loops / cfg.loop.rate_hz,
        ground_speed_s=stale_after_s(m.max_ground_speed_age_s, s.ground_speed_rate_hz),
        ground_speed_coast_s=m.ground_speed_coast_s,
        accel_s=stale_after_s(m.max_accel_age_s, s.accel_rate_hz),
        wheel_speed_sources=s.wheel_speed_sources,
        min_wheel_speed_rate_hz=s.min_wheel_speed_rate_hz,
        max_wheel_speed_arrival_age_s=s.max_wheel_speed_arrival_age_s)
