"""Low-level operators: the selective scan and its backends, the Mamba branch's fused kernels."""
from . import fused  # noqa: F401  (registers descpp::mamba_conv_silu and descpp::mamba_scan_gated)
from .scan import available_backends, selective_scan

__all__ = ["available_backends", "selective_scan"]
