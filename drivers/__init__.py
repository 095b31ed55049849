"""Drone-side code: the gateway process and vehicle/sensor drivers."""
