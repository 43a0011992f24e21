"""The batched MJX rollout (``rollout``), its static settings (``config``, free of JAX) and CPU
MuJoCo with the reference controller (``cpu``).

Importing this package imports nothing heavy: ``rollout`` imports MJX through ``quiet_mjx``, so
``segwalk_mjx.sim.config`` serves the sweep schema and ``segwalk validate`` without JAX.
"""
