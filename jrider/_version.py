"""The package's version (a module of its own: modules inside jrider read it without
importing the package)."""
__version__ = "0.1.0"
