"""Independent clearance check for metrics: the smallest distance between any two arm geoms that are
at least two joints apart, computed in full with coal every call (no culling, unlike the IK)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from robots.model import RobotModel
from tasks.collision import self_collision_pairs


class SelfClearance:
    """``update(q)`` → the minimum self distance (m) over all non-adjacent geom pairs."""

    def __init__(self, robot: RobotModel) -> None:
        self.model = robot.model
        self.data = robot.model.createData()
        self.geometry_model = robot.collision_model.copy()
        for a, b in self_collision_pairs(robot):
            self.geometry_model.addCollisionPair(pin.CollisionPair(a, b))
        self.geometry_data = pin.GeometryData(self.geometry_model)
        self.value = np.full(1, np.inf)

    def update(self, q: np.ndarray) -> float:
        # computeDistances returns the index of the closest pair (the pair count when there is none).
        closest = pin.computeDistances(self.model, self.data, self.geometry_model, self.geometry_data, q)
        results = self.geometry_data.distanceResults
        self.value[0] = results[closest].min_distance if closest < len(results) else np.inf
        return float(self.value[0])
