"""video2sim: monocular video of articulated objects -> simulator assets."""

__version__ = "0.1.0"
