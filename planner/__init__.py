"""Offline planning for laser-forming origami: mesh → net → process and thermal model → plan.

Pure computation: nothing in this package opens a port, a camera or reads the clock for
control purposes. Every length is in millimetres, time in seconds, power in watts, temperature
in degrees Celsius and angles in radians.
"""
