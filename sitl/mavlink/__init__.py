"""The SITL's ArduSub-compatible MAVLink 2 endpoint: transports, per-peer links, streams, micro-services,
signing and link fault injection. ``server.SitlServer`` ties them to a ``sitl.simulator.Simulator``."""
