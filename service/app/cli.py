"""``uavbrake``: the one command-line entry point. ``main(argv)`` only parses and wires."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from typing import Any

from protocols.errors import ConfigError
from service.core import controllers
from service.core.controllers.base import SlipReference

EPILOG_SIM = """\
examples:
  uavbrake sim --scenario dry                      readable summary, adaptive-optimal
  uavbrake sim --scenario paper --controller pid --json
  uavbrake sim --scenario wet --controller pid --slip-reference fixed:0.12 \
      --set ki_n_per_m=8000
  uavbrake sim --scenario configs/scenarios/my-runway.toml --seed 3
  uavbrake sim --scenario wet --brake-mode decel:medium      autobrake at 3 m/s^2
  uavbrake sim --brake-mode decel:low,max@3 --json           max from 3 s after the onset
  uavbrake sim --scenario wet --brake-mode stop-at:600        stop 600 m past the threshold

Scenarios live in configs/scenarios/*.toml (a name, or a path to your own file that
`extends = "_common.toml"`). Gains live in configs/controllers.toml, one table per controller.
The stop is v <= 0.5 m/s measured from the brake onset; efficiency = ideal / actual distance,
where the ideal applies the peak available friction at every instant with the same aircraft."""


EPILOG_CAMPAIGN = """\
examples:
  uavbrake campaign quick --out out/quick               40 landings, local cluster
  uavbrake campaign configs/campaigns/fleet.toml --out out/fleet --workers 2
  uavbrake campaign fleet --out out/fleet --resume      complete an interrupted run
  dask scheduler --host 127.0.0.1 --port 8786 &         a cluster of your own
  dask worker tcp://127.0.0.1:8786 --nthreads 1 --nworkers 2 &
  uavbrake campaign fleet --out out/fleet --scheduler tcp://127.0.0.1:8786

A spec names a base scenario, `landings`, a master `seed`, [[compare]] entries (controller,
slip_reference, set = ["GAIN=VALUE"]) and a [draw] table over scenario keys, e.g.
  "aircraft.mass_kg" = { uniform = [4000.0, 5500.0] }
  "initial.speed_mps" = { normal = [60.0, 3.0], clip = [52.0, 68.0] }
  headwind_mps = { uniform = [-5.0, 10.0] }
  "model_error.torque_per_force" = { loguniform = [0.7, 1.2] }
  runway = { surfaces = ["dry-asphalt", "wet-asphalt"] }
  # or runway = { peak_slip = [0.05, 0.3], peak_mu = [0.2, 1.2], falloff = [0.5, 0.9] }
Landing INDEX is the same from (seed, INDEX) alone. Rows reach DIR/results/part-*.parquet as
they finish (a killed campaign keeps them; --resume runs the rest). Each row's `command` column
re-runs it: uavbrake sim --scenario DIR/scenarios/NAME-INDEX.toml ... (docs/campaign.md)."""


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "n/a" if math.isnan(value) else f"{value:.4g}"
    return str(value)


def _print_summary(m: dict[str, Any]) -> None:
    plant = m["plant"]
    lines = [
        f"scenario {m['scenario']}  controller {m['controller']}  slip reference "
        f"{m['slip_reference']}  seed {m['seed']}",
        f"  aircraft {plant['mass_kg']:.0f} kg at {plant['v0_mps']:.1f} m/s, "
        f"{plant['braked_wheels']} braked wheels, {plant['load_per_braked_wheel_n']:.0f} N each "
        f"(static)",
    ]
    path = m.get("sensor_path")
    if path is not None:
        lines.append(f"  wheel speed over {path['wheel_speed_source']} at "
                     f"{path['wheel_speed_rate_hz']:g} Hz, "
                     f"{path['wheel_speed_latency_s'] * 1e3:g} ms"
                     + ("; ARMING REFUSED: below [sensors] min_wheel_speed_rate_hz or older "
                        "on arrival than max_wheel_speed_arrival_age_s, brakes released"
                        if path["arming_refused"] else ""))
    if m["stopped"]:
        lines.append(f"  stopped in {m['stopping_distance_m']:.1f} m and "
                     f"{m['stopping_time_s']:.2f} s from the brake onset")
    else:
        lines.append(f"  DID NOT STOP within the scenario's time limit "
                     f"({m['stopping_distance_m']:.1f} m covered)")
    if m.get("brake_mode", "max") != "max":
        rms = m["deceleration_rms_error_mps2"]
        mean = m["mean_deceleration_mps2"]
        lines.append(f"  brake mode {m['brake_mode']}: deceleration "
                     + (f"{mean:.2f} m/s^2 mean" if mean is not None else "not measured")
                     + (f", {rms:.2f} m/s^2 RMS from the target" if rms is not None else "")
                     + " (plant's truth, 1 s after the onset to the stop); stopped "
                     + f"{m['stop_position_m']:.1f} m past the runway threshold")
    lines += [
        f"  ideal stop {m['ideal_stopping_distance_m']:.1f} m  ->  braking efficiency "
        f"{m['braking_efficiency']:.3f}",
        f"  slip: RMS tracking error {m['slip_rms_error']:.4f}, max {m['max_slip']:.3f}, "
        f"wheel locked {m['wheel_lock_time_s']:.3f} s",
        f"  current: peak {m['peak_current_a']:.1f} A, energy {m['control_energy_a2s']:.0f} A^2 s,"
        f" performance index {m['performance_index']:.4g}",
        f"  {m['controller_steps']} controller steps in {m['wall_time_s']:.2f} s wall "
        f"({m['realtime_factor']:.1f}x real time)",
    ]
    print("\n".join(lines))


def _cmd_sim(args: argparse.Namespace) -> int:
    from plant_emulator.scenario import load_scenario
    from plant_emulator.sim import simulate
    from service.core.brake_modes import parse_timeline

    scenario = load_scenario(args.scenario)
    ref = SlipReference.parse(args.slip_reference) if args.slip_reference else None
    timeline = parse_timeline(args.brake_mode) if args.brake_mode else None
    if args.autopilot_log:
        from pathlib import Path

        from plant_emulator.autopilot_logs import autopilot_log_writer

        autopilot_log_writer(Path(args.autopilot_log))      # a bad suffix fails before the run

    def progress(t_s: float, speed_mps: float) -> None:
        print(f"\r  t = {t_s:5.1f} s  v = {speed_mps:5.1f} m/s", end="", file=sys.stderr,
              flush=True)

    show = not args.quiet and sys.stderr.isatty()
    gains = controllers.parse_gain_overrides(args.set)
    writer = None
    sink = None
    if args.log:
        from protocols.mcap_log import LogWriter, LogWriterConfig
        from service.lockstep.sim_log import run_info, sim_loop_sink

        # Small chunks: the sim outruns the wall clock, so age alone would make one chunk.
        writer = LogWriter(args.log, LogWriterConfig(drop_when_full=False,
                                                     chunk_size_bytes=256 * 1024))
        writer.write_run(run_info(scenario, args.controller, ref or scenario.slip_reference,
                                  args.seed, gains), log_time_ns=0)
        sink = sim_loop_sink(writer)
    try:
        result = simulate(scenario, args.controller, ref, args.seed, gains, loop_sink=sink,
                          progress=progress if show else None, brake_modes=timeline)
    finally:
        if writer is not None:
            health = writer.close()
            if health.degraded:
                print(f"uavbrake sim: warning: log {args.log} incomplete: {health.error}",
                      file=sys.stderr)
    if args.autopilot_log:
        from plant_emulator.autopilot_logs import write_autopilot_log

        tr = result.trace
        # The demand the autopilot sends: full braking from the scenario's brake onset.
        demand = (tr["t_s"] >= scenario.plant.initial.brake_onset_s - 1e-12).astype(float)
        write_autopilot_log(Path(args.autopilot_log), tr["t_s"], tr["speed_mps"],
                            tr["position_m"], tr["speed_mps"][:, None] * (1.0 - tr["slip"]),
                            demand)
    if show:
        print("\r" + " " * 40 + "\r", end="", file=sys.stderr)
    if args.json:
        print(json.dumps(result.metrics, indent=2, allow_nan=True))
    else:
        _print_summary(result.metrics)
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    from service.bench.registry import run_benchmarks

    results = run_benchmarks(quick=args.quick, only=args.only,
                             progress=None if args.json else print,
                             surface_seed=args.surface_seed, surface_base=args.surface_base,
                             surface_family=args.surface_family,
                             stall_ms=args.stall_ms)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def _cmd_service(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.app.service_main import run_service
    from service.config import load_service_config
    from service.runtime.journal import log_to_stderr

    log_to_stderr()  # the daemon's status lines, with journald's <priority> under systemd

    settings = list(args.set)
    if args.rate_hz:
        settings.append(f"loop.rate_hz={args.rate_hz}")
    if args.controller:
        settings.append(f'controller.name="{args.controller}"')
    cfg = load_service_config(args.config, settings)
    if args.reset_params:
        return _reset_params(cfg.mavlink.param_file)
    return run_service(cfg, Path(args.log_dir or cfg.log.directory))


def _reset_params(param_file: str) -> int:
    from pathlib import Path

    from service.daemon.param_store import reset

    if not param_file:
        raise ConfigError("--reset-params: [mavlink] param_file is empty: no parameters are "
                          "stored")
    removed = reset(Path(param_file))
    print(f"uavbrake service: {'removed' if removed else 'no'} stored parameters "
          f"({param_file}); the next start uses the config and gains files")
    return 0


def _cmd_params(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.config import load_service_config
    from service.core import controllers
    from service.daemon.param_store import ParamStore
    from service.daemon.param_table import ParamTable, markdown

    if args.markdown:
        print(markdown(), end="")
        return 0
    settings = list(args.set)
    if args.controller:
        settings.append(f'controller.name="{args.controller}"')
    cfg = load_service_config(args.config, settings)
    name = cfg.controller.name
    table = ParamTable(name, controllers.controller_class(name),
                       controllers.load_gains(name, None, cfg.gains_path()), cfg)
    stored = ""
    if cfg.mavlink.param_file:
        values, warnings = ParamStore(Path(cfg.mavlink.param_file)).load(name)
        applied, skipped = table.apply_stored(values)
        for warning in warnings + skipped:
            print(f"warning: {warning}", file=sys.stderr)
        stored = f"; {applied} stored in {cfg.mavlink.param_file}"
    print(f"{len(table.ids)} parameters of controller {name!r} and the service ({cfg.path}"
          f"{stored}); * = differs from the configured value, R = takes effect at a restart")
    for pname, param in table.params.items():
        value = table.value(pname)
        d = param.definition
        print(f"{pname:<16} {value:>12.6g}{'*' if value != param.default else ' '} "
              f"{'R' if d.restart else ' '} {d.unit or '-':<8} "
              f"[{param.min:g} .. {param.max:g}]  {d.description}")
    return 0


def _cmd_emulator(args: argparse.Namespace) -> int:
    from plant_emulator.faults import FaultInjector, load_faults
    from plant_emulator.node import EmulatorSettings
    from plant_emulator.scenario import load_scenario
    from service.core.brake_modes import parse_timeline
    from service.daemon.signing import read_signing_key
    from service.harness.runner import emulator_node

    scenario = load_scenario(args.scenario)
    faults = FaultInjector(load_faults(args.faults) if args.faults else (), args.seed)
    key = read_signing_key(args.signing_key_file) if args.signing_key_file else None
    nodes = tuple(range(scenario.plant.aircraft.braked_wheels))
    timeout = {}
    if args.command_timeout_s is not None:
        if not 0.0 < args.command_timeout_s < math.inf:
            raise ConfigError(f"--command-timeout-s {args.command_timeout_s}: must be finite "
                              f"and > 0")
        timeout = {"command_timeout_s": args.command_timeout_s}
    settings = EmulatorSettings(rate_hz=args.rate_hz, nodes=nodes,
                                sched_fifo_priority=args.sched_fifo_priority,
                                refuse_streams=tuple(args.refuse_stream),
                                brake_modes=parse_timeline(args.brake_mode)
                                if args.brake_mode else None, **timeout)
    node, close = emulator_node(scenario, args.mavlink, args.can_interface, args.can_channel,
                                settings, args.seed, key, faults)
    def progress(t_s: float, speed_mps: float) -> None:
        print(f"emulator: t = {t_s:6.1f} s  v = {speed_mps:5.1f} m/s", file=sys.stderr,
              flush=True)

    try:
        result = node.run(progress=None if args.quiet else progress)
    finally:
        close()
    text = json.dumps(result.as_dict(), indent=2)
    if args.result:
        with open(args.result, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.core.brake_modes import parse_timeline
    from service.harness.runner import run_demo

    demo = run_demo(args.scenario, args.controller, args.seed, Path(args.out), args.config,
                    progress=print, settings=args.set, mode=args.nodes,
                    brake_modes=parse_timeline(args.brake_mode) if args.brake_mode else None)
    print((demo.out_dir / "report.md").read_text())
    print(f"report: {demo.out_dir / 'report.md'}")
    return 0 if demo.emulator.stopped else 1


def _cmd_report(args: argparse.Namespace) -> int:
    from pathlib import Path

    from service.lockstep.paper_report import write_paper_report

    path = write_paper_report(Path(args.out), progress=print)
    print(f"report: {path}")
    return 0


def _cmd_campaign(args: argparse.Namespace) -> int:
    from service.campaign.run import run_campaign

    result = run_campaign(args.spec, args.out, workers=args.workers, scheduler=args.scheduler,
                          resume=args.resume, progress=None if args.quiet else sys.stderr,
                          report=not args.no_report)
    rate = result.ran / result.wall_s if result.wall_s > 0 else 0.0
    print(f"campaign {result.out_dir}: {result.rows} rows in results.parquet; ran {result.ran} "
          f"landings in {result.wall_s:.1f} s on {result.workers} worker threads ({rate:.2f} "
          f"landings/s), {result.skipped} already written")
    if result.duplicates:
        print(f"  {result.duplicates} rows were in two part files and are kept once")
    if result.report is not None:
        print(f"report: {result.report} (and report.md)")
    return 0


def _version() -> str:
    """``uavbrake 0.1.0 (core: compiled, plant: compiled)``: figures say which path made them."""
    from importlib.metadata import PackageNotFoundError, version

    from service.bench.registry import build_info

    try:
        number = version("uavbrake")
    except PackageNotFoundError:
        number = "unknown"
    info = build_info()
    return f"uavbrake {number} (core: {info['core']}, plant: {info['plant']})"


class _VersionAction(argparse.Action):
    """``--version``, worked out only when asked: the build check imports the benchmarks'
    registry and the plant's package, which ``uavbrake service`` never loads."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                 help: str | None = None) -> None:
        super().__init__(option_strings, dest=dest, default=argparse.SUPPRESS, nargs=0,
                         help=help)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: Any, option_string: str | None = None) -> None:
        print(_version())
        parser.exit()


def _cmd_analyze(args: argparse.Namespace) -> int:
    from service.analysis.analyze import cmd_analyze

    return cmd_analyze(args)


def _cmd_replay(args: argparse.Namespace) -> int:
    from service.analysis.replay import cmd_replay

    return cmd_replay(args)


EPILOG_ANALYZE = """\
examples:
  uavbrake sim --scenario dry --controller pid --slip-reference fixed:0.1 --log dry.mcap
  uavbrake analyze dry.mcap --out report/          summary.json, plots, report.html
  uavbrake analyze pid.mcap adaptive.mcap --out cmp/   side by side, overlaid plots
  uavbrake analyze /var/log/uavbrake/uavbrake-*.mcap --json
  uavbrake analyze flight.tlog                      MAVLink telemetry (BRAKE_STATUS)
  uavbrake analyze bus.log                          candump -L capture of the EMA bus
  uavbrake analyze 00000042.BIN log_12.ulg          an autopilot's own logs: touchdown,
                                                    rollout distance and time, deceleration,
                                                    slip and locks where wheel distances are
                                                    logged (each metric names its signal)
  uavbrake sim --scenario wet --autopilot-log wet.bin   an autopilot log to try it on

Sim and emulator logs are judged on the plant's truth and the ideal stop of the logged plant;
flight logs on the controller's reference speed and measured slip (no efficiency: the runway
friction is unknown). A truncated log is analysed as far as it goes; the report says what was
recovered. Open report.html in a browser: one file, images embedded."""


EPILOG_REPLAY = """\
examples:
  uavbrake replay dry.mcap --controller pid                  same gains: reproduces the log
  uavbrake replay dry.mcap --controller pid --set ki_n_per_m=30000
  uavbrake replay dry.mcap --controller open-loop --closed-loop --json
  uavbrake replay flight.mcap --controller pid --closed-loop --scenario wet

Open loop feeds the logged measurements of every BRAKING loop to a fresh controller per wheel
(with the logged gains when it is the logged controller, then --set) and compares its current
commands with the logged ones; the same controller and gains reproduce the log to within 1e-9 A.
--closed-loop also re-simulates the landing from the run record's plant, runway and seed
(--scenario for a flight log, which has none) and compares the outcomes."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="uavbrake",
        description="Anti-skid brake controller for fixed-wing UAV landing gear: the brake "
                    "service (daemon), the plant emulator, the lockstep simulator, the "
                    "emulator-in-the-loop demo, post-flight analysis and replay, reports and "
                    "benchmarks.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run `uavbrake COMMAND --help` for each command's options and examples.")
    parser.add_argument("--version", action=_VersionAction,
                        help="the version, and whether the core and the plant are compiled")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sim = sub.add_parser(
        "sim", help="run one landing in the lockstep simulator",
        description="Run a registered controller against the plant model, through the sensor "
                    "models, at the scenario's control rate; print a summary or JSON.",
        epilog=EPILOG_SIM, formatter_class=argparse.RawDescriptionHelpFormatter)
    sim.add_argument("--scenario", default="dry",
                     help="scenario name in configs/scenarios/ or a path to a .toml (default: "
                          "dry)")
    sim.add_argument("--controller", default="adaptive-optimal", choices=controllers.names(),
                     help="registered controller (default: adaptive-optimal, the paper's)")
    sim.add_argument("--slip-reference", metavar="fixed:VALUE|auto",
                     help="override the scenario's slip reference")
    sim.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default: 0)")
    sim.add_argument("--set", action="append", default=[], metavar="GAIN=VALUE",
                     help="override one controller gain from configs/controllers.toml; repeat")
    sim.add_argument("--brake-mode", metavar="MODE[,MODE@T]",
                     help="the brake mode from the brake onset (default: the scenario's "
                          "brake_mode, else max): max (at the friction limit), manual:D (the "
                          "demand D, 0..1, sets the clamp force), decel:A (a deceleration of A "
                          "m/s^2), decel:low|medium|high (1.7, 3.0, 4.5 m/s^2 by default, "
                          "[modes] in the service config), rto[:D] (rejected take-off: the "
                          "onset is the reject, max at or above [modes] rto_min_speed_mps, "
                          "else the demand D) or stop-at:X (stop X m past the runway "
                          "threshold: the touchdown lies [initial] touchdown_position_m past "
                          "it); the anti-skid under each. A timeline changes mode T s after "
                          "the onset: decel:low,max@3")
    sim.add_argument("--log", metavar="FILE.mcap",
                     help="write every loop to an MCAP log (the daemon's schema, with the "
                          "plant's truth)")
    sim.add_argument("--autopilot-log", metavar="FILE.{tlog,bin,ulg}",
                     help="also write the autopilot's side of the landing (its GNSS fixes, "
                          "ground speed and landed state; no brake data) as a ground "
                          "station's tlog, an ArduPilot DataFlash log or a PX4 ULog, by the "
                          "suffix: what `uavbrake analyze` reads from an aircraft without "
                          "the brake's log")
    sim.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    sim.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    sim.set_defaults(func=_cmd_sim)

    bench = sub.add_parser(
        "bench", help="run the benchmarks (speed, latency, efficiency figures)",
        description="Every benchmark of the project. Figures live here, never in timed tests.")
    bench.add_argument("--quick", action="store_true", help="short runs (seconds, for CI)")
    bench.add_argument("--json", action="store_true",
                       help="print one JSON object keyed by benchmark name")
    bench.add_argument("--only", action="append", metavar="NAME",
                       help="run only this benchmark; repeat")
    bench.add_argument("--surface-seed", type=int, metavar="N",
                       help="draw the surfaces bench's 200 runways with seed N instead of 14: "
                            "surfaces nothing was tuned on")
    bench.add_argument("--surface-base", metavar="SCENARIO",
                       help="land the surfaces bench's runways under this scenario's aircraft, "
                            "speed and brake instead of dry's (e.g. light, heavy, or a path to "
                            "a scenario file of your own)")
    bench.add_argument("--surface-family", metavar="FAMILY",
                       help="draw the surfaces bench's runways from this family of friction "
                            "laws: burckhardt (the default), magic-formula, table (measured-"
                            "curve shapes: flat top, shoulder, steep fall-off, a second "
                            "maximum before or after the peak) or all (one JSON block per "
                            "family); docs/plant.md section 1")
    bench.add_argument("--stall-ms", type=float, metavar="N",
                       help="in the demo bench, pause the service's control thread once per "
                            "run for N ms at a random instant of its braking (drawn, and "
                            "reported with the run), to check its re-entry after a stall "
                            "(docs/reliability.md)")
    bench.set_defaults(func=_cmd_bench)

    rep = sub.add_parser(
        "report", help="regenerate the paper reproduction (figures 2-9 and tables)",
        description="Runs the simulator on the paper's case and on every scenario with every "
                    "controller, and writes the paper's figures 2-9 as PNG plus a markdown "
                    "table set beside the paper's 21.6 s and 702.5 m.",
        epilog="example:\n  uavbrake report paper --out docs/results   (about 2 minutes)",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    rep.add_argument("which", choices=["paper"], help="which report (only 'paper' for now)")
    rep.add_argument("--out", default="docs/results", help="output folder")
    rep.set_defaults(func=_cmd_report)

    svc = sub.add_parser(
        "service", help="run the brake controller daemon (what systemd starts)",
        description="The real-time daemon: MAVLink in (wheel distance, ground speed, IMU, landed "
                    "state, BRAKE_COMMAND) and out (HEARTBEAT, BRAKE_STATUS, STATUSTEXT, "
                    "parameters), EMA status in and current commands out on CAN, one MCAP log "
                    "per run. SIGTERM releases the brakes and closes the log.",
        epilog="example:\n  uavbrake service --config configs/service.toml --log-dir /tmp/logs\n"
               "The config file can also be named by $UAVBRAKE_CONFIG; arguments win.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    svc.add_argument("--config", help="service TOML (default: $UAVBRAKE_CONFIG, then "
                                      "configs/service.toml)")
    svc.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override one config value, checked like the file (repeatable), e.g. "
                          "--set can.channel=can1 --set loop.sched_fifo_priority=50")
    svc.add_argument("--log-dir", help="override [log] directory")
    svc.add_argument("--rate-hz", type=float, help="override [loop] rate_hz")
    svc.add_argument("--controller", choices=controllers.names(),
                     help="override [controller] name")
    svc.add_argument("--reset-params", action="store_true",
                     help="remove the parameters stored in [mavlink] param_file (those set "
                          "over MAVLink) and exit: the next start uses the config and gains "
                          "files alone")
    svc.set_defaults(func=_cmd_service)

    par = sub.add_parser(
        "params", help="list the MAVLink parameters and the values the service would use",
        description="The parameters a ground station sees (configs/parameters.toml): for the "
                    "config's controller and the service, each with the value the next start "
                    "uses (the config and gains files, then what is stored in [mavlink] "
                    "param_file), its unit, its range and its description.",
        epilog="examples:\n"
               "  uavbrake params --config /etc/uavbrake/service.toml   what the aircraft "
               "would use\n"
               "  uavbrake params --controller pid\n"
               "  uavbrake params --markdown      the list in docs/service.md, every "
               "controller's\n"
               "A ground station sets them over MAVLink (PARAM_SET); `uavbrake service "
               "--reset-params`\nremoves the stored ones.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    par.add_argument("--config", help="service TOML (default: $UAVBRAKE_CONFIG, then "
                                      "configs/service.toml)")
    par.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                     help="override one config value, as for `uavbrake service` (repeatable)")
    par.add_argument("--controller", choices=controllers.names(),
                     help="override [controller] name")
    par.add_argument("--markdown", action="store_true",
                     help="print the whole table as the Markdown of docs/service.md instead")
    par.set_defaults(func=_cmd_params)

    emu = sub.add_parser(
        "emulator", help="run the plant emulator node on real buses",
        description="The landing gear in software, in real time: plays the autopilot on MAVLink "
                    "and the EMAs on CAN, lands once, prints the outcome as JSON.",
        epilog="example (two shells, or two network namespaces):\n"
               "  uavbrake emulator --scenario dry --mavlink udpout:127.0.0.1:14550 \\\n"
               "      --can-interface udp_multicast --can-channel 239.74.163.2\n"
               "  uavbrake service --config my-udp-multicast.toml\n\n"
               "faults: a TOML file of [[fault]] tables (kind, start_s after touchdown,\n"
               "duration_s, wheel, magnitude); the kinds are listed in plant_emulator/faults.py\n"
               "and docs/reliability.md, e.g.\n"
               "  [[fault]]\n  kind = \"ema_status_lost\"\n  start_s = 2.0\n  duration_s = 0.3\n"
               "  wheel = 1",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    emu.add_argument("--scenario", default="dry", help="scenario name or path (default: dry)")
    emu.add_argument("--faults", metavar="FILE",
                     help="inject the faults of this TOML file (see below; default: none)")
    emu.add_argument("--signing-key-file", metavar="FILE",
                     help="sign MAVLink with this key (the service's signing_key_file) when the "
                          "service requires signing")
    emu.add_argument("--mavlink", default="udpout:127.0.0.1:14550",
                     help="pymavlink connection string towards the service")
    emu.add_argument("--can-interface", default="socketcan",
                     help="python-can interface (socketcan, udp_multicast, virtual)")
    emu.add_argument("--can-channel", default="vcan0", help="python-can channel")
    emu.add_argument("--rate-hz", type=float, default=500.0,
                     help="tick rate: CAN status and wheel distance per tick (default 500)")
    emu.add_argument("--command-timeout-s", type=float, metavar="S",
                     help="each EMA releases on its own when no valid command came for this "
                          "long (default: 20 ms, the requirement this project puts to the EMA, "
                          "docs/reliability.md); raise it only for a service run below 50 Hz")
    emu.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    emu.add_argument("--brake-mode", metavar="MODE[,MODE@T]",
                     help="the brake mode its BRAKE_COMMAND asks for from the brake onset, as "
                          "`uavbrake sim --brake-mode` takes it (default: the scenario's)")
    emu.add_argument("--refuse-stream", type=int, action="append", default=[], metavar="MSG_ID",
                     help="answer MAV_CMD_SET_MESSAGE_INTERVAL for this message id with DENIED "
                          "(e.g. 9000, WHEEL_DISTANCE), as an autopilot that refuses; repeatable")
    emu.add_argument("--sched-fifo-priority", type=int, default=0, metavar="1..99",
                     help="run the emulator loop SCHED_FIFO (needs CAP_SYS_NICE; default off)")
    emu.add_argument("--result", help="also write the JSON result to this file")
    emu.add_argument("--quiet", action="store_true",
                     help="no progress line per simulated second on stderr")
    emu.set_defaults(func=_cmd_emulator)

    demo = sub.add_parser(
        "demo", help="an emulator-in-the-loop landing with a log and a report (the main job)",
        description="Runs the emulator and the service together, lands once, compares with the "
                    "lockstep simulator, and writes result.json, report.md, the service's MCAP "
                    "log and its analysis. By default the service is a `uavbrake service` "
                    "process of its own and the emulator runs in this one, as on the aircraft "
                    "(two machines): CAN between them on the unix_dgram interface, MAVLink on "
                    "UDP loopback. No root and no SocketCAN needed; as root both loops run "
                    "SCHED_FIFO.",
        epilog="examples:\n  uavbrake demo --scenario wet --out out/\n"
               "  uavbrake demo --nodes threads     # both nodes as threads of this process\n"
               "  uavbrake demo --set mavlink.signing_key_file=/path/to/signing.key\n"
               "      # signed: the emulator, playing the autopilot, signs with the same key\n"
               "While it runs, the printed MAVProxy command reaches the service; with signing,\n"
               "make the key file from a passphrase and give MAVProxy the same one: `module\n"
               "load signing`, then `signing key PASSPHRASE` (docs/service.md#signing).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    demo.add_argument("--scenario", default="dry", help="scenario name or path (default: dry)")
    demo.add_argument("--controller", choices=controllers.names(),
                      help="override the service config's controller")
    demo.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    demo.add_argument("--brake-mode", metavar="MODE[,MODE@T]",
                      help="the brake mode the emulator's BRAKE_COMMAND asks for from the "
                           "brake onset, and the lockstep twin's, as `uavbrake sim "
                           "--brake-mode` takes it (default: the scenario's, else max)")
    demo.add_argument("--out", default="out", help="output folder (default: out/)")
    demo.add_argument("--config", help="service TOML (default: configs/service.toml)")
    demo.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                      help="override one service config value (repeatable), e.g. "
                           "--set loop.rate_hz=250")
    demo.add_argument("--nodes", choices=("processes", "threads"), default="processes",
                      help="the service in a process of its own (default) or both nodes as "
                           "threads of this process")
    demo.set_defaults(func=_cmd_demo)

    camp = sub.add_parser(
        "campaign", help="a Monte Carlo landing campaign on Dask (local or a cluster)",
        description="Draw landings from a campaign spec (a base scenario, distributions over "
                    "its keys, the controllers to compare), run each with each controller as a "
                    "Dask task, and write DIR/results.parquet (a row per landing and "
                    "controller: the drawn values, the `uavbrake sim --json` metrics and the "
                    "command that reproduces it), DIR/report.html and DIR/report.md.",
        epilog=EPILOG_CAMPAIGN, formatter_class=argparse.RawDescriptionHelpFormatter)
    camp.add_argument("spec", metavar="SPEC.toml",
                      help="campaign spec: a path, or a name in configs/campaigns/ (quick, "
                           "fleet)")
    camp.add_argument("--out", required=True, metavar="DIR", help="output folder")
    camp.add_argument("--workers", type=int, metavar="N",
                      help="local cluster size, one single-threaded worker process each "
                           "(default: one per core)")
    camp.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                      help="run on this existing Dask cluster instead of a local one")
    camp.add_argument("--resume", action="store_true",
                      help="complete an interrupted campaign in DIR: run only the rows no "
                           "part file holds")
    camp.add_argument("--no-report", action="store_true",
                      help="results.parquet only, no report.html/report.md")
    camp.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    camp.set_defaults(func=_cmd_campaign)

    analyze = sub.add_parser(
        "analyze", help="post-flight analysis of MCAP logs (also .tlog, candump -L, and an "
                        "autopilot's .tlog, DataFlash .bin or ULog .ulg: the rollout)",
        description="The landing metrics of `uavbrake sim --json`, the log's health (lateness, "
                    "deadline misses, lost records, rejects, mode and fault timeline) and plots, "
                    "for one log or several side by side.",
        epilog=EPILOG_ANALYZE, formatter_class=argparse.RawDescriptionHelpFormatter)
    analyze.add_argument("logs", nargs="+", metavar="LOG",
                   help="a .mcap log (or .tlog, a candump -L .log, an ArduPilot .bin or a "
                        "PX4 .ulg); several to compare")
    analyze.add_argument("--out", metavar="DIR",
                   help="write summary.json, plots (PNG), report.md and report.html here")
    analyze.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    analyze.add_argument("--no-plots", action="store_true", help="with --out: tables only (faster)")
    analyze.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    analyze.add_argument("--brake-output", type=int, metavar="N",
                   help="in an autopilot's log, the servo output that carries the brake "
                        "demand (ArduPilot's SERVO<N>, scaled by SERVO<N>_MIN, _MAX and "
                        "_REVERSED where the log has them): the demand's largest and mean "
                        "value over the rollout and its delay after touchdown")
    analyze.set_defaults(func=_cmd_analyze)

    replay = sub.add_parser(
        "replay", help="replay a logged landing through a controller (open or closed loop)",
        description="Check a controller, or other gains, against a logged landing: feed the "
                    "logged measurements through it and compare its commands with the logged "
                    "ones; optionally re-simulate the landing with it.",
        epilog=EPILOG_REPLAY, formatter_class=argparse.RawDescriptionHelpFormatter)
    replay.add_argument("log", metavar="LOG.mcap", help="an MCAP log (sim, emulator or flight)")
    replay.add_argument("--controller", choices=controllers.names(),
                   help="registered controller (default: the logged one)")
    replay.add_argument("--set", action="append", default=[], metavar="GAIN=VALUE",
                   help="override one gain (on top of the logged gains when replaying the "
                        "logged controller, else configs/controllers.toml); repeat")
    replay.add_argument("--slip-reference", metavar="fixed:VALUE|auto",
                   help="override the logged slip reference")
    replay.add_argument("--closed-loop", action="store_true",
                   help="also re-simulate the landing with the controller and compare outcomes")
    replay.add_argument("--scenario", help="closed loop: take plant and runway from this scenario "
                                      "(needed for flight logs, which log no plant)")
    replay.add_argument("--json", action="store_true", help="print one JSON object")
    replay.add_argument("--out", metavar="DIR",
                        help="write replay.json and replay_current.png here")
    replay.set_defaults(func=_cmd_replay)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as e:
        print(f"uavbrake {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"uavbrake {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
