"""The release number, in one place (the package, the autotune cache key and pyproject read it)."""
__version__ = "0.3.1"
