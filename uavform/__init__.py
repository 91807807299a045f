"""uavform: formation flight for teams of UAVs and UGVs (Xie 2007, Chapters 4-7).

Core modules (everything in this package except :mod:`uavform.app`) are pure computation:
no sockets, threads or files.  See ``docs/architecture.md``.
"""

__version__ = "0.1.0"
