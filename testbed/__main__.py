import sys

from testbed.cli import entry

sys.exit(entry())
