"""The Desc++ network: local fusion, context aggregation, projection."""
from .descpp import DescPP
from .ensemble import RollEnsemble, with_roll_ensemble

__all__ = ["DescPP", "RollEnsemble", "with_roll_ensemble"]
