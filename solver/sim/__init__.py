"""Swarm simulation: state as arrays, one vectorised velocity selection per step,
dynamics, continuous collision detection and metrics. Pure computation, no files."""

from .collisions import ContactTracker, segment_min_distance
from .engine import SimResult, SwarmSpec, simulate

__all__ = ["ContactTracker", "SimResult", "SwarmSpec", "segment_min_distance", "simulate"]
