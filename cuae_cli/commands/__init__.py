"""`cuae train|fit-mixture|evaluate` subcommand modules (configure(parser) / run(args) -> int)."""
