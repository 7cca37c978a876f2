"""Peer implementations the benchmark suite compares armplan against.

Benchmark-only: these modules import roboticstoolbox-python and pyroboplan
(the ``bench`` extra); nothing in the product imports them.
"""

__all__: list[str] = []
