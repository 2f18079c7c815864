"""The robot side of Robo-ABC: affordance query, dense correspondence, grasp
selection, the PyBullet Franka scene and the HTTP API. Imports stay light here;
each subpackage loads its heavy dependencies when used."""
