"""drake-swing: loading parts onto a swinging conveyor trolley with a UR5, as a Drake diagram.

The method is Myhre and Egeland, "Tracking a Swinging Target with a Robot Manipulator using
Visual Sensing": a particle filter estimates the trolley orientation from two cameras with a
spherical-pendulum model whose centre-of-mass parameters are learned online, a predictor bridges
the camera rate to the robot's 125 Hz, and a trajectory in the trolley frame is tracked by the UR5.
"""

__version__ = "0.1.0"
