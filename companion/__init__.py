"""ventnav companion daemon: route loading, compression, MAVLink link, guidance, zenoh and flight log."""
