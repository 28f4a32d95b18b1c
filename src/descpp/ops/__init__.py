"""Low-level operators: the selective scan and its backends."""
from .scan import available_backends, selective_scan

__all__ = ["available_backends", "selective_scan"]
