"""Ground station: a web swarm monitor (``goalswarm gcs``) with the fused map and mission control."""
