"""One module per `wmra` subcommand. Each defines `register(subparsers)`, which adds its parser and sets
`func(args, config) -> int`. `controller.cli` lists them in the order `wmra --help` shows."""
