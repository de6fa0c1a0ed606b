"""`zenfleet config`: print the resolved configuration (or what is wrong with it), or the reference of every key."""

from __future__ import annotations

import argparse
import sys

from zenfleet.config.errors import ConfigError, flags_named
from zenfleet.config.loader import config_to_dict, dumps_toml, load_config
from zenfleet.config.schema import Config


def add_config_args(parser: argparse.ArgumentParser) -> None:
    """The options every command that takes a config shares."""
    parser.add_argument("--config", metavar="PATH", help="TOML preset (default: the embedded defaults)")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="dotted override, repeatable, e.g. --set world.n_robots=20",
    )
    parser.add_argument("--seed", type=int, help="shorthand for --set seed=N")


def config_from_args(args: argparse.Namespace) -> Config:
    overrides = list(args.overrides)
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    with flags_named({"seed": "--seed"} if args.seed is not None else {}):
        return load_config(args.config, overrides)


def report_config_error(prog: str, exc: ConfigError) -> int:
    print(f"{prog}: {exc}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="zenfleet config", description=__doc__)
    add_config_args(parser)
    parser.add_argument("--out", metavar="PATH", help="write the resolved TOML here instead of stdout")
    parser.add_argument("--reference", action="store_true",
                        help="print the configuration reference (every key: type, default, unit, range) as markdown")
    args = parser.parse_args(argv)
    if args.reference and (args.config or args.overrides or args.seed is not None):
        parser.error("--reference describes the schema: it takes no --config, --set or --seed")
    try:
        cfg = config_from_args(args)
    except ConfigError as exc:
        return report_config_error(parser.prog, exc)
    if args.reference:
        from zenfleet.config.reference import reference_markdown

        text = reference_markdown()
    else:
        text = dumps_toml(config_to_dict(cfg))
    if args.out:
        try:
            with open(args.out, "w") as fh:
                fh.write(text)
        except OSError as exc:
            print(f"{parser.prog}: --out: {exc}", file=sys.stderr)
            return 2
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
