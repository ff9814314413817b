"""``python -m shiftbench``: the command line."""
from shiftbench.cli import entry

entry()
