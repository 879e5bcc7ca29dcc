"""The twin's simulator: scene, optics, Mitsuba rendering (twin.simulator.render), sensor,
raw files (DNG), the captured-BTF material, exposure checks, and synthetic sessions with their
truth (twin.simulator.capture)."""
