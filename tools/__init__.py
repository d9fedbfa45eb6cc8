"""The `swarm` command line: launching, analysis, plots, sweeps and benchmarks."""
