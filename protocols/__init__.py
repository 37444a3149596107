"""ventnav contract layer: types, encodings and tables shared by the companion, the SITL and the TUI.

This package does no I/O: it parses and produces text and arrays, never opens files or sockets.
"""
