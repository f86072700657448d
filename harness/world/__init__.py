"""The Python units of a driving scenario: road, traffic, risk, driver, speed, input profiles.

Imports ``cosim`` only.
"""
