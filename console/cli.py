"""``usv-console`` command line (DESIGN.md §5)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from console.config import ConfigError, load_config
from console.gnc.grid import MapError

DEFAULT_SCENARIO = "open-water"


class CLIError(Exception):
    """Bad input on the command line: printed as one line, exit status 2."""


def _load(scenario: str, config_path: str | None):
    from sim.scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(scenario)
        if config_path:
            sc_cfg = load_config(config_path, base=sc.config)
            from dataclasses import replace

            sc = replace(sc, config=sc_cfg)
        return sc
    except (ScenarioError, ConfigError, MapError) as e:
        raise CLIError(str(e)) from None


def cmd_run(args: argparse.Namespace) -> int:
    from console.runner import ProgressBar, run_scenario, write_trace

    sc = _load(args.scenario, args.config)
    if args.seed is not None and args.seed < 0:
        raise CLIError("--seed must be >= 0")
    if args.backend == "hardware":
        raise CLIError("the hardware backend is not available yet in this version "
                       "(RPLIDAR/Arduino/Qualisys I/O lands with the hardware issue)")
    bar = ProgressBar(f"run {sc.name}")
    result = run_scenario(sc, seed=args.seed, realtime=args.realtime, progress=bar)
    bar.close()
    rep = result.report
    if args.trace:
        write_trace(args.trace, result)
    text = json.dumps(rep, indent=2)
    if args.report:
        p = Path(args.report)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text + "\n", encoding="utf-8")
        print(f"{sc.name}: {rep['outcome']} in {rep['time_s']} s sim ({rep['wall_s']} s wall), "
              f"min clearance {rep['min_clearance_m']} m, travelled {rep['path_length_m']} m "
              f"-> {p}", file=sys.stderr)
    else:
        print(text)
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    from console.server import serve

    scenario = args.scenario or DEFAULT_SCENARIO
    sc = _load(scenario, args.config)  # bad scenario/config: one line, exit 2, before any port opens
    return serve(scenario=scenario, host=args.host, port=args.port,
                 config=sc.config if args.config else None, backend=args.backend)


def cmd_scenarios(args: argparse.Namespace) -> int:
    from sim.scenario import builtin_scenarios, load_scenario

    for name, path in builtin_scenarios().items():
        sc = load_scenario(path)
        print(f"{name:28s} {sc.description}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from console.bench import run_bench

    res = run_bench(quick=args.quick, progress=not args.json)
    if args.json:
        print(json.dumps(res))
    else:
        print(json.dumps(res, indent=2))
    return 0


def cmd_rplidar_decode(args: argparse.Namespace) -> int:
    from console.io.rplidar import rplidar_decode_main

    rc = rplidar_decode_main(args.file)
    return 2 if rc else 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="usv-console",
        description="Autonomy stack and operator console for small autonomous surface vessels "
                    "(A* + LOS + modified Dynamic Window, after the NTNU C/S Saucer thesis).",
    )
    sub = p.add_subparsers(dest="command")

    s = sub.add_parser("serve", help="start the console on a backend (default: simulator)")
    s.add_argument("--backend", choices=["sim", "hardware"], default="sim")
    s.add_argument("--scenario", default=None, help=f"built-in name or TOML file (default {DEFAULT_SCENARIO})")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=8000)
    s.add_argument("--config", default=None, help="TOML configuration overrides")
    s.set_defaults(func=cmd_serve)

    r = sub.add_parser("run", help="run a scenario headless and write a JSON report")
    r.add_argument("scenario", help="built-in scenario name or scenario TOML file")
    r.add_argument("--report", help="write the JSON report here (default: print it)")
    r.add_argument("--trace", help="write one CSV row per guidance tick here")
    r.add_argument("--record", help="record an MCAP log (not available yet)")
    r.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    r.add_argument("--realtime", action="store_true", help="run at wall-clock speed")
    r.add_argument("--config", default=None, help="TOML configuration overrides")
    r.add_argument("--backend", choices=["sim", "hardware"], default="sim")
    r.set_defaults(func=cmd_run)

    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=cmd_scenarios)

    d = sub.add_parser("rplidar-decode", help="raw RPLIDAR bytes -> one JSON line per revolution")
    d.add_argument("file", help="a raw byte capture of an RPLIDAR A1/A2 standard scan")
    d.set_defaults(func=cmd_rplidar_decode)

    b = sub.add_parser("bench", help="measure the hot paths on this machine")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--quick", action="store_true", help="fewer repetitions")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        args = parser.parse_args(["serve"] + (argv or []))
    if getattr(args, "record", None):
        print("usv-console: error: --record (MCAP) is not available yet", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except CLIError as e:
        print(f"usv-console: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("usv-console: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
