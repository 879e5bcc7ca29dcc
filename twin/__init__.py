"""Simulation side of btf-rig-twin: rig, kinematics, sampling, motion, MuJoCo, planner.

Importing it (or any twin module) changes no environment variable: the MuJoCo OpenGL default
for offscreen pictures is set by the program entry points (twin.gl_env).
"""
