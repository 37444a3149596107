"""ventnav SITL: a 6-DOF AUV in a current and a vent plume behind an ArduSub-like autopilot."""
