"""Simulated world: procedural houses, raycast camera, vehicle dynamics, MAVLink autopilot, evaluation."""
