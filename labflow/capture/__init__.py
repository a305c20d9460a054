"""Camera captures and PSF analysis (pure numpy)."""
