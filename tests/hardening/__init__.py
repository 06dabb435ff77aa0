"""Hardening tests (issue #8): fuzzing, faults, floods, churn, shutdown, security, soak.

Every test has a fast CI form; the long form runs with ``FACECAST_SLOW=1``.
"""
