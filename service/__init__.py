"""The MDSSB analysis service: store, REST API, job pool and live sessions.

The service orchestrates; every step of the algorithm lives in the `mdssb` library.
"""
