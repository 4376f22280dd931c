"""The subcommands, one module per group: each parses its options, calls one library function of the same
name and prints. ``cnmp_cli.cli`` holds the app's entry point, exit codes and signals."""

# imported in the order --help lists them: the pipeline, then the lab
from cnmp_cli.commands import record, data, train, predict, compare, execute, studies  # noqa: F401, I001
from cnmp_cli.commands.common import app

__all__ = ["app"]
