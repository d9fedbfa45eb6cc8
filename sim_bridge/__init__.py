"""The plant process: integration, simulated sensors, fault injection, MCAP recorder."""
