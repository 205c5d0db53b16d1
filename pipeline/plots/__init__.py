"""Pictures of results (matplotlib Agg or OpenCV, imported only when drawing).

- `odometry`: x-z trajectories and devkit error curves (``advo eval --plots``, ``advo run``'s
  ``trajectory.png``).
- `attention`: AD-VO's attention maps as coloured overlays (``advo vo run --attention``).
"""
