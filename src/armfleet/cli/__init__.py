"""The ``armfleet`` command line: thin subcommands that read and write files."""

from armfleet.cli.main import main

__all__ = ["main"]
