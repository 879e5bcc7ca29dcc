"""btf-rig-twin's model of the rig, in two rooms with the utilities they share:

- ``twin.planner``: the rig's description and kinematics, sampling patterns, jerk-limited
  moves, the MuJoCo model and its collision checks, the capture planner and its report. The
  real rig runs on this half too (firmware_bridge drives the servos along its plans).
- ``twin.simulator``: the twin's scene, optics, Mitsuba rendering, sensor model and raw files,
  and ``simulate`` (synthetic sessions with their truth).
- here: errors and exit codes, atomic file writes, YAML reading, colour maths, the lens model,
  the session layout and journal, the HTML report helper, the dask connection, and the MuJoCo
  OpenGL default that the program entry points set (twin.gl_env).

Importing any of it changes no environment variable.
"""
