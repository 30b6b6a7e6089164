"""CordViP training package."""

from importlib.metadata import version

__version__ = version("cordvip")
