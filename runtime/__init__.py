"""What the processes share: key expressions, wire messages, the zenoh session helper, clocks."""
