"""`faithpilot check-config PATH`: validate a config file and exit (0 valid, 2 invalid)."""

from __future__ import annotations

import sys

from faithpilot.config import ConfigError, load_config


def add_arguments(parser) -> None:
    parser.add_argument("path", help="config file (TOML)")


def run(args) -> int:
    try:
        load_config(args.path)
    except ConfigError as exc:
        print(exc, file=sys.stderr)
        return 2
    print(f"{args.path}: valid")
    return 0
