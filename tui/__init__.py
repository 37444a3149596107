"""ventnav terminal UI (Textual): live over zenoh, or replaying an MCAP flight log. Never speaks MAVLink."""
