"""The `dexlab` subcommands, one module per group, each adding its parsers and handlers."""
