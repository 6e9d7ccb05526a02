"""Dimensions of the simulated world: the Nao V6 top camera, the SPL field and its markings, the
goals, the robots and the ball."""

from __future__ import annotations

# Nao V6 top camera.
HFOV_DEG = 56.3
VFOV_DEG = 43.7
CAMERA_HEIGHT_M = 0.5

# SPL field (rules 2020+); lengths along x, widths along y, measured to the line centres.
FIELD_LENGTH_M = 9.0
FIELD_WIDTH_M = 6.0
BORDER_STRIP_M = 0.7
CARPET_HALF_LENGTH_M = FIELD_LENGTH_M / 2 + BORDER_STRIP_M
CARPET_HALF_WIDTH_M = FIELD_WIDTH_M / 2 + BORDER_STRIP_M
LINE_WIDTH_M = 0.05
CENTRE_CIRCLE_RADIUS_M = 0.75
PENALTY_AREA_LENGTH_M = 1.65
PENALTY_AREA_WIDTH_M = 4.0
GOAL_AREA_LENGTH_M = 0.6
GOAL_AREA_WIDTH_M = 2.2
PENALTY_MARK_DISTANCE_M = 1.3
MARK_SIZE_M = 0.1
GOAL_INNER_WIDTH_M = 1.5
GOAL_HEIGHT_M = 0.8
GOAL_DEPTH_M = 0.5
GOAL_POST_DIAMETER_M = 0.1

ROBOT_WIDTH_M = 0.3
ROBOT_DEPTH_M = 0.2
ROBOT_HEIGHT_M = 0.58
BALL_RADIUS_M = 0.05
