"""The compiled estimation kernel (numba): the whole per-message numeric chain on preallocated arrays."""
