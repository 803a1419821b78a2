"""File formats and atomic writes; the only part of the package that touches the disk."""
