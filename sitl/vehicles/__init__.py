"""Vehicle parameter files (TOML), one per vehicle; loaded by sitl.vehicle.load_vehicle."""
