"""The PyBullet (DIRECT) Franka Panda scene: grasp execution, scoring and video recording."""
