"""The version of msmpc (one place; ``msmpc.__version__`` and saved files read it)."""

__all__ = ["__version__"]

__version__ = "0.1.0"
