"""Hardware: the marker and thermal camera interfaces and their real implementations.

This package owns framing and device protocols and nothing else; it imports nothing else of
laserfold, so that the simulated devices in ``sim_hw`` and the controller can both rely on it.
"""
