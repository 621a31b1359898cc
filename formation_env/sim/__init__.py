"""The simulator: the state block, the step, the episodes' draws.

The state's named layout, the step's stages and compiled kernels,
realism, obstacles and avoidance, episodes drawn ahead.
"""
