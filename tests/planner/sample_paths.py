"""A joint-space polyline shared by the trajectory-stage tests (free of the planner's output)."""

import numpy as np

WAYPOINTS = np.array(
    [
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.8, -0.3, -0.5, 0.4, 0.6, 0.2],
        [1.2, 0.2, -1.0, -0.3, 1.0, -0.5],
        [0.5, 0.3, -0.4, 0.0, 0.5, 0.0],
    ]
)
