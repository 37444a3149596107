"""Built-in scenario files (TOML); loaded by name with sitl.scenario.load_scenario."""
