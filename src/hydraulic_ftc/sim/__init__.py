"""The compiled closed-loop kernel and its Python API."""
