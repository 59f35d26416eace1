"""One module per `video2sim` subcommand; see video2sim/cli.py."""
