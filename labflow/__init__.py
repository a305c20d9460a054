"""labflow: a diffractive-optics lab's designs, fabrication and measurements as one versioned record."""

__version__ = "0.1.0"
