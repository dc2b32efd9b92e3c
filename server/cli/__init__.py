"""The ``agebot`` command.

Subcommands: ``serve`` (the whole cell), ``drive`` (one drive process), ``controller`` (the
controller process with the API and the store), ``hmi`` (the operator HMI process), ``check``
(pre-flight check of a recipe), ``simulate`` (a recipe in virtual time through the full stack),
``users`` (the cell's users and roles).
"""

from __future__ import annotations

import importlib
import sys

COMMANDS = {
    "serve": ("server.cli.serve", "start the cell: router, controller, seven drives, HMI"),
    "drive": ("server.drives.process", "one simulated servo drive (started by serve)"),
    "controller": ("server.controller.process", "controller, API and store (started by serve)"),
    "hmi": ("server.hmi.process", "the operator HMI (started by serve)"),
    "check": ("server.cli.recipe_cmd", "pre-flight check of a recipe"),
    "simulate": ("server.cli.simulate", "run a recipe in virtual time through the full stack"),
    "users": ("server.cli.users", "add, list, change and remove the cell's users"),
}


def usage() -> str:
    lines = ["usage: agebot COMMAND [options]   (agebot COMMAND --help for the options)", ""]
    lines += [f"  {name:<11} {text}" for name, (_, text) in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``agebot`` console script."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help"):
        print(usage())
        return 0
    command, rest = args[0], args[1:]
    if command not in COMMANDS:
        print(f"agebot: unknown command {command!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name = COMMANDS[command][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith(module_name.rsplit(".", 1)[0]):
            print(f"agebot {command}: not built yet in this version ({exc.name} is missing)",
                  file=sys.stderr)
            return 2
        raise
    return int(module.main(rest))


if __name__ == "__main__":
    raise SystemExit(main())
