"""Simulation of drives from an HD map: routes, motion sources, sensors, procedural worlds."""
