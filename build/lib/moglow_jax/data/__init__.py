"""Data: BVH files, forward kinematics, MoGlow features and augmentation, the dataset and its download."""
