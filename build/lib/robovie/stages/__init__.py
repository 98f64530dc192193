"""Stages: each pipeline core with bus-shaped messages in and out (pure, no Zenoh).

A service wraps one stage with the runtime; the offline replay pipeline and lockstep
simulation call the same stages in-process, so all three run the same code.
"""
