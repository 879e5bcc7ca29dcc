"""Which texels of a heightfield see a point: twin.visibility's march (the plan's reliability
model uses the same one on the scene's height maps, and the planner imports no pipeline)."""
from twin.visibility import visible_from

__all__ = ["visible_from"]
