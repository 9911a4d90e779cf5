"""One module per `wmra` subcommand. Each defines `register(sub, common)`, which adds its parser (with the common
options as a parent) and sets `func(args, config) -> int`. `controller.cli` lists them in the order `wmra --help`
shows."""
