"""`swarm conformance`: one agent under test against a scripted bridge (docs/protocol.md)."""
