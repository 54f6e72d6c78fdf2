"""Models: MoGlow (autoregressive), the fixed-length convolutional Glow, and baselines."""
