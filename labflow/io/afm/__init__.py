"""Readers of AFM vendor files into SI channels: :func:`read_afm` picks the format."""

from labflow.io.afm.dispatch import file_bytes, read_afm, read_afm_bytes
from labflow.io.afm.model import AfmChannel, AfmFile

__all__ = ["AfmChannel", "AfmFile", "file_bytes", "read_afm", "read_afm_bytes"]
