"""Oscillating droplet in a central conservative force field (see README.md here)."""
from shiftbench_cases.oscillating_droplet.case import OscillatingDroplet, exact_solution
from shiftbench_cases.oscillating_droplet.case import shiftbench_register_cases  # noqa: F401 (hook)

__all__ = ["OscillatingDroplet", "exact_solution"]
