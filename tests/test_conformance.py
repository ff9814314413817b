"""Every registered shifter passes the conformance checks (the one line a plugin package adds)."""
from shiftbench.testing import TestShifterConformance  # noqa: F401
