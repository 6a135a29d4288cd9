"""Live student sessions: the wire format, the session core, and the bridge that carries
them over Zenoh."""
