"""Detector protocol, ZMQ client, confidence gate and multi-view confirmation."""
