"""The `granp` subcommands: each module declares its arguments (`add_arguments(parser)`) and runs
(`run(args)`); `granp.cli` wires them. Modules import the library inside `run`, so `granp --help`
loads no torch."""
