"""The Desc++ network: local fusion, context aggregation, projection."""
from .descpp import DescPP

__all__ = ["DescPP"]
