"""Procedural houses, mesh loading and object annotations."""
