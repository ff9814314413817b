"""Built-in shifting methods, one per file (installed as ``shiftbench_plugins``)."""
