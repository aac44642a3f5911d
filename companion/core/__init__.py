"""Pure algorithms: numpy, OpenCV and scikit-fmm only; no sockets, clocks, env vars or printing."""
