"""The rig's model and the capture planner (rig, physical description, kinematics, sampling,
motion, ordering, MuJoCo model, collision checks, arrivals and their caches, timeline, plan,
calibration stages, reliability and the plan report): what the real rig runs on."""
