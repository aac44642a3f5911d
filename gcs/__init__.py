"""Ground station: web swarm monitor."""
