"""Built-in suite run files (TOML)."""
