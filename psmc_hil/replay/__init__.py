"""Replay and post-analysis of gateway MCAP logs (``psmc-hil replay``)."""
