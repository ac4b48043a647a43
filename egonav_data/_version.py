"""The toolkit's version, in one place (written into every dataset and run)."""

__version__ = "0.1.0"
