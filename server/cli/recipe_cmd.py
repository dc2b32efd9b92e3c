"""``agebot check RECIPE``: the pre-flight check of a recipe file, before anything moves.

Exit status: 0 when the recipe is clean (warnings allowed), 1 with a readable report when it
is refused (YAML, model, reach, limits, collision, chamber time), 2 on a usage error (bad
option, unreadable robot/cell config or points file). ``--json`` prints the report the API
sends (``CheckReport.as_dict``) instead of the text.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from agebot_core.checks.preflight import CheckReport, check_recipe
from agebot_core.errors import AgebotError
from agebot_core.frames import Cell
from agebot_core.params import AXIS_NAMES, RobotParams
from agebot_core.recipe import RecipeError
from agebot_core.units import joints_from_display
from server.bus.config import load_cell_config, load_robot_config
from server.recipes import load_recipe_file


class UsageError(Exception):
    """A bad option or an unreadable input other than the recipe (exit status 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(f"{self.prog}: {message}")


def build_parser(prog: str = "agebot check") -> argparse.ArgumentParser:
    parser = _Parser(prog=prog, description="Pre-flight check of a recipe: reach on one elbow "
                     "branch, joint and PM limits at 2 kHz, wrist singularities, collisions "
                     "with the chambers and stations, speeds, chamber times.")
    parser.add_argument("recipe", help="recipe file (YAML)")
    add_common_arguments(parser)
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument("--quiet", action="store_true", help="print only errors and the verdict")
    return parser


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared with ``agebot simulate``."""
    parser.add_argument("--config", default=None, help="robot config YAML (default: packaged)")
    parser.add_argument("--cell", default=None, help="cell config YAML (default: packaged)")
    parser.add_argument("--points", default=None, metavar="FILE",
                        help="taught points as JSON: {name: {frame, pcs, values, elbow}} "
                             "(mm, deg)")
    parser.add_argument("--data-dir", default=None, metavar="DIR",
                        help="read the taught points from the store in DIR")
    parser.add_argument("--start", default=None, metavar="J",
                        help="start joints 'd1,th1,th2,th3,l1,l2,l3' in mm and deg "
                             "(default: the parked pose)")
    parser.add_argument("--solid-stations", action="store_true",
                        help="model the load/unload stations as solid blocks")


def parse_start(text: str | None) -> list[float] | None:
    """``'600,0,60,30,63.6,63.6,63.6'`` (mm, deg) -> joints [m, rad]."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.replace(" ", "").split(",")]
    except ValueError:
        raise UsageError(f"--start = {text!r} must be 7 numbers separated by commas") from None
    if len(values) != 7 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"--start = {text!r} must be 7 finite numbers "
                         f"({', '.join(AXIS_NAMES)} in mm and deg)")
    return [float(v) for v in joints_from_display(values)]


def load_points(points_file: str | None, data_dir: str | None) -> dict[str, dict[str, Any]]:
    """Taught points from a JSON file or from a store."""
    out: dict[str, dict[str, Any]] = {}
    if data_dir is not None:
        from server.store import Store

        try:
            store = Store(Path(data_dir))
        except Exception as exc:  # the store names the problem
            raise UsageError(f"--data-dir = {data_dir!r}: {exc}") from None
        try:
            for p in store.list_points():
                out[p.name] = {"frame": p.frame, "pcs": p.pcs, "values": list(p.values),
                               "elbow": p.elbow}
        finally:
            store.close()
    if points_file is not None:
        try:
            data = json.loads(Path(points_file).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise UsageError(f"--points = {points_file!r}: {exc}") from None
        if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
            raise UsageError(f"--points = {points_file!r} must hold a JSON object "
                             "{name: {frame, pcs, values, elbow}}")
        out.update(data)
    return out


def load_configs(config: str | None, cell: str | None) -> tuple[RobotParams, Cell]:
    """Robot parameters and cell, or a UsageError naming the file."""
    try:
        params, _ = load_robot_config(config)
        return params, load_cell_config(cell)
    except AgebotError as exc:
        raise UsageError(str(exc)) from None


def run_check(args: argparse.Namespace) -> CheckReport:
    """Load and check ``args.recipe``; the report of a refused recipe has errors."""
    params, cell = load_configs(args.config, args.cell)
    points = load_points(args.points, args.data_dir)
    start = parse_start(args.start)
    try:
        loaded = load_recipe_file(args.recipe)
    except RecipeError as exc:
        return CheckReport.from_recipe_error(exc)
    return check_recipe(loaded, params, cell, points, start,
                        solid_stations=args.solid_stations)


def main(argv: list[str]) -> int:
    """Entry point of ``agebot check``."""
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # --help
            return int(exc.code or 0)
        if not Path(args.recipe).is_file():
            raise UsageError(f"agebot check: {args.recipe}: no such file")
        report = run_check(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report.as_dict(), allow_nan=False))
    elif args.quiet:
        lines = report.text().splitlines()
        keep = [ln for ln in lines if ": error: " in ln] + [ln for ln in lines if
                                                            "check passed" in ln
                                                            or "check FAILED" in ln]
        print("\n".join(keep))
    else:
        print(report.text())
    return 0 if report.ok else 1
