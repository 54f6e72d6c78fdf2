"""moglow-jax: MoGlow (Henter, Alexanderson, Beskow 2020) in JAX.

Folders: ``flows`` (bijectors), ``models`` (MoGlow, the fixed-length Glow, baselines),
``data`` (BVH, kinematics, features, dataset), ``training`` (optimiser, loop, checkpoints),
``synthesis`` (control paths, rendering), ``evaluation`` (metrics).
"""

__version__ = "0.1.0"
