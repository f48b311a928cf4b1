"""Simulated hardware speaking the real protocols: a GRBL marker on a pseudo terminal, a thermal
camera over a simulated sheet, and deterministic fault injection for dry runs and tests.
"""
