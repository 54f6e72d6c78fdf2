"""The pretrained models shipped with the package, one folder each (read by :mod:`moglow_jax.runs.pretrained`)."""
