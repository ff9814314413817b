"""Built-in benchmark cases, one per folder (installed as ``shiftbench_cases``)."""
