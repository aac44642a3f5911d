"""Adapters to the outside: MAVLink autopilot link, swarm bus, wire codecs."""
