"""Grasp candidates and selection (Robo-ABC Sec. 3.4): point cloud -> p* -> nearest feasible grasp.

Modules: ``pointcloud`` (depth -> object cloud, p*), ``candidates`` (antipodal sampler,
GraspGroup import), ``select`` (feasibility + argmin), ``planner`` (the whole step),
``pipeline`` (closed loop on a synthetic scene with the simulated Franka), ``cli``.
"""
