"""A small physically based renderer: light paths as functions of primary samples."""
