"""Structure learning: the OBIK algorithm, from 3D tracks to a kinematic model and joint values."""
