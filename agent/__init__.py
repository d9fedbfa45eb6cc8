"""The agent process: its role, its loop, the local-frame law applied."""
