"""descpp: Desc++ descriptor enhancement for visual SLAM front ends."""
from .api import Enhancer, load_model
from .config import PRESETS, ModelConfig, get_config
from .version import __version__
from .weights import CheckpointError, save_weights

__all__ = ["CheckpointError", "Enhancer", "ModelConfig", "PRESETS", "__version__", "get_config",
           "load_model", "save_weights"]
