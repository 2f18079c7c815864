"""Synthetic egocentric hand-object clips and robot-view scenes with ground truth (PyBullet).

The project's embedded default data: the demo, the tests and the benchmarks run
on it. ``objects`` builds procedural household objects, ``hand`` the articulated
hand, ``clips`` renders egocentric clips, ``scenes`` robot-view RGB-D scenes,
``gt`` reads the ground truth back, ``preview`` draws contact sheets.
"""
