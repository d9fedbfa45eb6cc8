"""The pure core: configs, graph and target shape, the layered law, the offline
simulator, metrics and gain certification. Imports numpy and pydantic only."""
