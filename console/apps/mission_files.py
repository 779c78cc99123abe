"""``usv-console mission``: convert mission files and print their JSON Schema (issue 18
item 4; console/missions/files.py, docs/missions.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def _origin(text: str | None, default: Any) -> Any:
    from console.errors import CLIError
    from console.missions.files import MissionFileError, Origin

    if text is None:
        return default
    try:
        lat, lon = (float(v) for v in text.split(","))
        return Origin(lat, lon)
    except (ValueError, MissionFileError) as e:
        raise CLIError(f"--origin: expected LAT,LON in degrees ({e})") from None


def _kind(path: str) -> str:
    return "plan" if path.endswith(".plan") else "json"


def main(args: argparse.Namespace) -> int:
    from console.config import ConfigError, load_config
    from console.errors import CLIError
    from console.missions import files as mf

    if args.action == "schema":
        text = json.dumps(mf.MISSION_SCHEMA, indent=1) + "\n"
        if args.out:
            Path(args.out).write_text(text, encoding="utf-8")
            print(f"-> {args.out}", file=sys.stderr)
        else:
            print(text, end="")
        return 0
    try:
        cfg = load_config(args.config) if args.config else None
    except ConfigError as e:
        raise CLIError(str(e)) from None
    from console.config import Config

    mc = (cfg or Config()).mission
    default = mf.Origin(mc.origin_lat_deg, mc.origin_lon_deg)
    origin = _origin(args.origin, None)
    try:
        if _kind(args.input) == "plan":
            m = mf.load_plan(args.input, origin)  # None: the plan's home position
        else:
            m = mf.load(args.input)
        out_origin = origin or m.origin or default
        if _kind(args.output) == "plan":
            mf.save_plan(args.output, m, out_origin)
        else:
            mf.save(args.output, mf.MissionFile(m.items, m.zones, out_origin))
    except mf.MissionFileError as e:
        raise CLIError(str(e)) from None
    except OSError as e:
        raise CLIError(f"cannot write {args.output}: {e.strerror or e}") from None
    print(f"{args.input} -> {args.output}: {len(m.items)} item(s), {len(m.zones)} zone(s), "
          f"origin {out_origin.lat_deg:.7f}, {out_origin.lon_deg:.7f}", file=sys.stderr)
    return 0


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "mission", help="convert mission files (.mission.json <-> QGroundControl .plan)",
        description="Mission files (docs/missions.md): a usv-console mission (JSON, its schema "
                    "from `mission schema`) or a QGroundControl .plan, by the file's extension.")
    sp = p.add_subparsers(dest="action", required=True)
    c = sp.add_parser("convert", help="IN -> OUT (by extension: .plan or JSON)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--origin", default=None, metavar="LAT,LON",
                   help="the map frame's origin (default: the plan's home position, the "
                        "mission file's origin, or [mission] origin_lat_deg/origin_lon_deg)")
    c.add_argument("--config", default=None, help="TOML configuration (for the origin)")
    s = sp.add_parser("schema", help="print the mission file's JSON Schema")
    s.add_argument("--out", default=None, help="write it here")
    p.set_defaults(func=main)
    return p
