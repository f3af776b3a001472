"""bonesph: implant indentation of trabecular bone with smoothed-particle hydrodynamics.

Importing the package is cheap: nothing is compiled and no heavy module is loaded until a
function that needs it is called.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
