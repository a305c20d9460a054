"""labflow: a diffractive-optics lab's designs, fabrication and measurements as one versioned record."""

from labflow import threads as _threads

__version__ = "0.1.0"

_threads.configure()  # before torch is imported anywhere in labflow: thread count, passive waits
