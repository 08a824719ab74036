"""The command line: `testbed compile | solve | sweep | reproduce | search | explore`."""

from testbed.cli.main import main

__all__ = ["main"]
