"""``btf_pixel_sampler``: the twin's Mitsuba sampler (JIT variants).

Mitsuba's own samplers seed lane i of a launch with TEA(seed, i), so a pixel's noise depends on
where it sits in the film and a crop would not reproduce the full frame. This sampler seeds each
(pixel, sample) with TEA(global pixel index, TEA(seed, sample index)): a pixel's samples are the
same whatever else is rendered, and the region render equals the full frame bit for bit (module
doc of twin.simulator.render). ``configure(ids, spp)`` sets the global pixel index of every film pixel of
the next launch; the camera (twin.simulator.render.camera) reads ``lane_pixel`` and ``jitter``.
"""
from __future__ import annotations

import numpy as np


def pixel_sampler_class(mi):
    """The sampler class for the current Mitsuba variant (defined after mi.set_variant)."""
    import drjit as dr

    class PixelSampler(mi.Sampler):
        """Independent samples keyed by (global pixel, sample index, seed); see module doc."""

        def __init__(self, props=mi.Properties()):
            super().__init__(props)
            self.pixel_ids = mi.UInt32(0)
            self.spp = 1

        def configure(self, ids, spp):
            self.pixel_ids, self.spp = mi.UInt32(np.asarray(ids, np.uint32)), int(spp)

        def seed(self, seed, wavefront_size=2**32 - 1):
            super().seed(seed, wavefront_size)
            lane = dr.arange(mi.UInt32, wavefront_size)
            spp = dr.opaque(mi.UInt32, self.spp)
            fp = lane // spp
            j = lane - fp * spp
            gid = dr.gather(mi.UInt32, self.pixel_ids, fp)
            sd = mi.UInt32(seed)
            dr.make_opaque(sd)  # a literal seed would compile one kernel per seed
            h, _ = mi.sample_tea_32(sd, j)
            v0, v1 = mi.sample_tea_32(gid, h)
            self.rng = mi.PCG32()
            self.rng.seed(mi.UInt64(v0), mi.UInt64(v1))
            tmp = mi.PCG32(self.rng)  # the first 2D sample is the pixel jitter: expose it exactly
            self.lane_pixel, self.jitter = gid, mi.Point2f(tmp.next_float32(), tmp.next_float32())

        def next_1d(self, active=True):
            return self.rng.next_float32(active)

        def next_2d(self, active=True):
            return mi.Point2f(self.next_1d(active), self.next_1d(active))

        def clone(self):
            s = PixelSampler()
            s.pixel_ids, s.spp = self.pixel_ids, self.spp
            s.set_sample_count(self.sample_count())
            for k in ("rng", "lane_pixel", "jitter"):
                if hasattr(self, k):
                    setattr(s, k, getattr(self, k))
            return s

        def fork(self):
            return self.clone()

    return PixelSampler


def register(mi):
    """Register ``btf_pixel_sampler`` for the current variant."""
    cls = pixel_sampler_class(mi)
    mi.register_sampler("btf_pixel_sampler", lambda p: cls(p))
