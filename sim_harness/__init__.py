"""Spawn a fleet of agents with a simulated sensor field and ground station, inject faults, judge."""
