"""The detector server and its backends: the SITL backend that emulates SAM3 from ground truth
(``backend``, ``service``, ``stream``), the SAM3 backend (``sam3``), the text matcher (``textmatch``),
the ZMQ server (``server``) and ``goalswarm detector`` (``cli``)."""
