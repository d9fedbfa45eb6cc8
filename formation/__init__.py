"""The pure core: configs, graph and target shape, the layered law and other laws by
name, the offline simulator, metrics and gain certification. Imports numpy and pydantic
only."""
