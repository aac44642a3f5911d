"""The simulated world: vehicles and their dynamics, the voxel collider, the cameras (OpenGL raster
by default, Embree raycast as reference), the lockstep world of N vehicles, the open (no-scene)
world, the camera streams and camera-only mode for an external autopilot."""
