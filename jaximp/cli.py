"""The ``jaximp`` command line. Errors in options or inputs are printed without a traceback."""

from __future__ import annotations

import argparse
import sys

from jaximp.errors import JaximpError


def _info(args) -> int:
    from jaximp.arm import load_arm
    from jaximp.info import summary

    print(summary(load_arm(args.arm, ee_site=args.ee_site, ee_body=args.ee_body)))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaximp", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    info = sub.add_parser("info", help="print a summary of an arm model")
    info.add_argument("arm", nargs="?", default="puma560", help="bundled name or MJCF/URDF path (default puma560)")
    info.add_argument("--ee-site", default="ee", help="end-effector site name")
    info.add_argument("--ee-body", default=None, help="end-effector body/link name (instead of a site)")
    info.set_defaults(func=_info)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (JaximpError, FileNotFoundError, ValueError) as exc:
        print(f"jaximp {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
