"""Fault tests: fuzzing, floods, churn, shutdown, security and soak against real servers.

Every test has a fast CI form; the long form runs with ``FACECAST_SLOW=1``.
"""
