"""Collision-free joint paths with OMPL (RRTConnect or RRT*) over the five actuated joints.

The state space is the Table 4.2 box; a state is valid when the collision model keeps its
clearances. OMPL's Python API here is 2.x: `space.allocState()` and index assignment.
"""
from __future__ import annotations

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from crane import description as desc

from .collision import CollisionModel

JOINTS = desc.ACTUATED_JOINTS

ou.setLogLevel(ou.LogLevel.LOG_WARN)


class PlanningError(RuntimeError):
    """No collision-free path; the message says why (start, goal or search)."""


def _state(space, values):
    state = space.allocState()
    for i, v in enumerate(values):
        state[i] = float(v)
    return state


def straight_is_valid(model: CollisionModel, start, goal, step: float = 0.02) -> bool:
    """Whether the joint-space line start -> goal keeps clear, checked every `step` (rad or m)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    n = max(2, int(np.ceil(np.max(np.abs(goal - start)) / step)) + 1)
    return all(model.is_valid(start + s * (goal - start)) for s in np.linspace(0.0, 1.0, n))


def plan_path(model: CollisionModel, start, goal, *, planner: str = "rrtconnect",
              time_s: float = 1.0, resolution: float = 0.004) -> np.ndarray:
    """Waypoints (N, 5) from start to goal, both included, every edge collision-free."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    if not model.is_valid(start):
        raise PlanningError("start is in collision: " + "; ".join(model.violations(start)))
    if not model.is_valid(goal):
        raise PlanningError("goal is in collision: " + "; ".join(model.violations(goal)))
    if straight_is_valid(model, start, goal):
        return np.stack([start, goal])
    space = ob.RealVectorStateSpace(len(JOINTS))
    bounds = ob.RealVectorBounds(len(JOINTS))
    for i, joint in enumerate(JOINTS):
        lo, hi = desc.JOINT_LIMITS[joint]
        bounds.setLow(i, lo)
        bounds.setHigh(i, hi)
    space.setBounds(bounds)
    for _attempt in range(3):
        setup = og.SimpleSetup(space)
        setup.setStateValidityChecker(lambda s: model.is_valid([s[i] for i in range(len(JOINTS))]))
        setup.getSpaceInformation().setStateValidityCheckingResolution(resolution)
        setup.setStartAndGoalStates(_state(space, start), _state(space, goal))
        info = setup.getSpaceInformation()
        setup.setPlanner(og.RRTstar(info) if planner == "rrtstar" else og.RRTConnect(info))
        solved = setup.solve(time_s)
        if not solved or str(setup.getLastPlannerStatus()) != "Exact solution":
            raise PlanningError(f"{planner} found no collision-free path in {time_s} s "
                                f"({setup.getLastPlannerStatus()})")
        setup.simplifySolution(min(0.2, time_s))
        path = setup.getSolutionPath()
        points = np.array([[path.getState(k)[i] for i in range(len(JOINTS))]
                           for k in range(path.getStateCount())])
        points[0], points[-1] = start, goal
        # OMPL checks edges at its own resolution; a thin contact can slip between its samples,
        # so every edge is checked again densely before the path is trusted
        if all(straight_is_valid(model, a, b, step=0.005) for a, b in zip(points[:-1], points[1:])):
            return points
    raise PlanningError(f"{planner} found no collision-free path: every path found grazed an obstacle "
                        f"between OMPL's checks")
