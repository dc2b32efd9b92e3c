"""``agebot users``: the cell's users on its host (the first admin comes from here).

    agebot users add NAME --role ROLE     password from a prompt, or the first line of stdin
    agebot users passwd NAME              the same for a new password
    agebot users remove NAME
    agebot users list

It works on the store of ``--data-dir`` (default ``./data``, as ``agebot serve``), also while
the cell runs: the controller sees a new user within a second. Anyone with a shell on the
cell's host and write access to the data directory manages users, as with a vendor's
controller cabinet; over the API only an admin does (docs/security.md).
"""

from __future__ import annotations

import argparse
import getpass
import sys

from server.roles import ROLE_TEXT, ROLES
from server.store import Store, StoreError

WHO = "agebot users"
"""How the store's audit log names this command."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="agebot users",
                                     description="Manage the cell's users and roles.")
    parser.add_argument("--data-dir", default="data", help="store folder (default ./%(default)s)")
    sub = parser.add_subparsers(dest="action", required=True)
    add = sub.add_parser("add", help="add a user (password from a prompt or stdin)")
    add.add_argument("name")
    add.add_argument("--role", required=True, choices=ROLES,
                     help="; ".join(f"{r}: {t}" for r, t in ROLE_TEXT.items()))
    passwd = sub.add_parser("passwd", help="set a user's password (prompt or stdin)")
    passwd.add_argument("name")
    remove = sub.add_parser("remove", help="remove a user")
    remove.add_argument("name")
    sub.add_parser("list", help="list the users and their roles")
    return parser


def read_password(name: str) -> str:
    """A new password for ``name``: asked twice on a terminal, else the first line of stdin."""
    if not sys.stdin.isatty():
        return sys.stdin.readline().rstrip("\r\n")
    first = getpass.getpass(f"password for {name}: ")
    if getpass.getpass("again: ") != first:
        raise StoreError("the two passwords differ: nothing changed")
    return first


def main(argv: list[str]) -> int:
    """Run ``agebot users``; 0 on success, 2 with a message on a refusal."""
    args = build_parser().parse_args(argv)
    try:
        with Store(args.data_dir) as store:
            if args.action == "list":
                for user in store.list_users():
                    print(f"{user.name:<24} {user.role}")
                if not store.has_users():
                    print("no users: a loopback cell is a local pendant (operator role "
                          "without a login)")
            elif args.action == "add":
                user = store.add_user(args.name, read_password(args.name), args.role, who=WHO)
                store.audit("user", who=WHO, detail={"add": user.name, "role": user.role})
                print(f"user {user.name!r} added with the {user.role} role")
            elif args.action == "passwd":
                if store.user_role(args.name) is None:
                    raise StoreError(f"user {args.name!r} does not exist")
                store.update_user(args.name, password=read_password(args.name), who=WHO)
                store.audit("user", who=WHO, detail={"update": args.name, "password": True})
                print(f"password of {args.name!r} changed")
            elif args.action == "remove":
                if not store.delete_user(args.name):
                    raise StoreError(f"user {args.name!r} does not exist")
                store.audit("user", who=WHO, detail={"remove": args.name})
                print(f"user {args.name!r} removed")
    except StoreError as exc:
        print(f"agebot users: {exc}", file=sys.stderr)
        return 2
    return 0
