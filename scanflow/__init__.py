"""scanflow: shared code of the scanflow stages (SE(3) maths, canonical files, logging, errors)."""

__version__ = "0.1.0"
