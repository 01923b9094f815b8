"""gpatlas: probabilistic tactile shape exploration with GP implicit surfaces and GPAtlasRRT."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("gpatlas")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
