"""swarmvo's service, CLI and tools around the solver core."""

__version__ = "0.1.0"
