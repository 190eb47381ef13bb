"""tubeloc: visual route localization and scene cleaning.

Importing the package has no side effects: no I/O, no logging configuration, no registry scanning
beyond the explicit imports of the built-in methods.
"""

__version__ = "0.1.0"

from tubeloc.errors import ConfigError, DataError, TubelocError

__all__ = ["ConfigError", "DataError", "TubelocError", "__version__"]
