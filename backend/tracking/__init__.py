"""Visual tracking for the bionic eye: paper 002's spatiogram / symmetric-KL particle-filter
tracker (``spatiogram``, ``particle_filter``, the ``vergence track`` command in ``track_cli``)
beside the eye plant's own modules.

Nothing is imported here, so importing one module of the package does not pull in the
others (or numba)."""
