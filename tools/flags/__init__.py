"""The flags of the `swarm` verbs, without typer: their values checked, and laid over a config."""
