"""`wmra config`: show the effective configuration and where each value came from, or check a file."""

from __future__ import annotations

import json


def register(sub, common) -> None:
    p = sub.add_parser("config", parents=[common], help="show the effective configuration, or check a file",
                       description=__doc__.splitlines()[0])
    actions = p.add_subparsers(title="actions", metavar="ACTION", required=True)
    show = actions.add_parser("show", parents=[common], help="every effective value and its source "
                                                              "(built-in defaults, a file, the command line)")
    show.set_defaults(func=run_show)
    check = actions.add_parser("check", parents=[common], help="check a configuration file; exit 1 naming the "
                                                                "first key that is wrong")
    check.add_argument("file", metavar="FILE", help="the TOML file to check")
    check.set_defaults(func=run_check)


def _toml_value(value) -> str:
    # TOML and JSON agree on strings, numbers, booleans and lists of them; nan and inf never pass the check.
    return json.dumps(value)


def run_show(args, config) -> int:
    rows = [(f"{section}.{key}", value, config.origin(f"{section}.{key}"))
            for section, table in config.data.items() for key, value in table.items()]
    if args.json:
        print(json.dumps({"source": config.source,
                          "settings": {k: {"value": v, "from": origin} for k, v, origin in rows}}, indent=2))
        return 0
    print(f"# configuration: {config.source}")
    width = max(len(k) for k, _, _ in rows)
    for dotted, value, origin in rows:
        print(f"{dotted:<{width}} = {_toml_value(value)}    # {origin}")
    return 0


def run_check(args, config) -> int:
    from controller.config import load_config

    checked = load_config(args.file)  # raises ConfigError naming the file, key, value and what is allowed
    changed = len(checked.origins)
    if args.json:
        print(json.dumps({"file": args.file, "ok": True, "keys_set": changed}))
    else:
        print(f"{args.file}: ok ({changed} key{'' if changed == 1 else 's'} set, the rest are the built-in defaults)")
    return 0
