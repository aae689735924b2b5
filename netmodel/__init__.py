"""The emulated network: topology, loss, delay, wire format and zenoh session settings."""
