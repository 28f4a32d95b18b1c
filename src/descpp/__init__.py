"""descpp: Desc++ descriptor enhancement for visual SLAM front ends."""
from .api import Enhancer, load_model
from .config import PRESETS, ModelConfig, get_config
from .weights import CheckpointError, save_weights

__version__ = "0.2.0"

__all__ = ["CheckpointError", "Enhancer", "ModelConfig", "PRESETS", "__version__", "get_config",
           "load_model", "save_weights"]
