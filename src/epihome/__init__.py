"""epihome: visual homing of a unicycle robot through the essential matrix with a virtual target.

Data flow (one sub-package per stage)::

    perception  -> estimation -> state     -> observer -> control -> robot
    (camera,       (E solvers,   (E -> rho,    (scale of   (polar     (unicycle
     scenes)        RANSAC)       alpha, phi)   rho)        law)       kinematics)

``sim`` wires the stages into closed loops; ``experiments``, ``plotting`` and ``cli`` sit on top.
"""

from __future__ import annotations

__version__ = "0.1.0"
