"""The application layer: the ``robo-abc`` command line and the demo.

They use all three library layers (``abc_memory`` -> ``runtime`` -> ``flows``),
so they live above them; nothing in the library imports this package.
"""

from abc_memory import __version__

__all__ = ["__version__"]
