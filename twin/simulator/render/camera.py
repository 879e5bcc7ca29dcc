"""``btf_rig_camera``: the twin's Mitsuba sensor, the rig camera in OpenCV conventions.

Each sample ray goes through the exact inverse of the true Brown-Conrady distortion (Newton in
float32), so no remap or resampling blur is needed; it reads the pixel of every lane from a table
(from the pixel sampler, twin.simulator.render.sampler, in JIT variants), so any set of pixels renders in
one launch.
"""
from __future__ import annotations

import numpy as np


def rig_camera_class(mi):
    """The sensor class for the current Mitsuba variant (defined after mi.set_variant)."""
    import drjit as dr

    jit = dr.is_jit_v(mi.Float)

    class RigCamera(mi.Sensor):
        """Pinhole + exact Brown-Conrady camera in OpenCV conventions (twin.simulator.optics); the pixel
        of each lane comes from the PixelSampler (JIT) or a per-film-pixel table (scalar)."""

        def __init__(self, props):
            super().__init__(props)
            self.pixel_sampler = None
            self.table = np.zeros(1, np.int64)
            self.width = 1

        def configure(self, cam, C, R, ids):
            o = lambda v: dr.opaque(mi.Float, float(v)) if jit else float(v)  # noqa: E731
            self.k = [o(cam.fx), o(cam.fy), o(cam.cx), o(cam.cy)] + [o(d) for d in cam.dist]
            self.C = [o(c) for c in C]
            self.R = [[o(R[i, j]) for j in range(3)] for i in range(3)]
            self.width = int(cam.width)
            self.table = np.asarray(ids, np.int64)
            self.np_cam, self.np_C, self.np_R = cam, np.asarray(C, float), np.asarray(R, float)

        def _direction(self, u, v):
            fx, fy, cx, cy, k1, k2, p1, p2, k3 = self.k
            xd, yd = (u - cx) / fx, (v - cy) / fy
            x, y = xd, yd
            for _ in range(6):  # Newton on the forward model, as twin.simulator.optics.undistort_normalized
                r2 = x * x + y * y
                rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                drad = k1 + r2 * (2 * k2 + 3 * k3 * r2)
                fxv = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
                fyv = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
                jxx = rad + 2 * x * x * drad + 2 * p1 * y + 6 * p2 * x
                jyy = rad + 2 * y * y * drad + 6 * p1 * y + 2 * p2 * x
                jxy = 2 * x * y * drad + 2 * p1 * x + 2 * p2 * y
                det = jxx * jyy - jxy * jxy
                x, y = x - (jyy * fxv - jxy * fyv) / det, y - (jxx * fyv - jxy * fxv) / det
            R = self.R
            d = [R[i][0] * x + R[i][1] * y + R[i][2] for i in range(3)]
            return dr.normalize(mi.Vector3f(*d))

        def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
            wav, weight = self.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), wavelength_sample, active)
            if jit:
                s = self.pixel_sampler
                gid, jit_xy = s.lane_pixel, s.jitter
                py = gid // self.width
                u = mi.Float(gid - py * self.width) + jit_xy.x - 0.5  # Mitsuba i + 0.5 -> OpenCV i
                v = mi.Float(py) + jit_xy.y - 0.5
            else:
                size = self.film().size()
                fx_, fy_ = position_sample.x * size[0], position_sample.y * size[1]
                ix, iy = min(int(fx_), size[0] - 1), min(int(fy_), size[1] - 1)
                g = int(self.table[iy * size[0] + ix])
                u, v = g % self.width + (fx_ - ix) - 0.5, g // self.width + (fy_ - iy) - 0.5
            d = self._direction(u, v)
            return mi.Ray3f(mi.Point3f(*self.C), d, time, wav), weight

        def sample_ray_differential(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
            ray, w = self.sample_ray(time, wavelength_sample, position_sample, aperture_sample, active)
            return mi.RayDifferential3f(ray), w

    return RigCamera


def register(mi):
    """Register ``btf_rig_camera`` for the current variant."""
    cls = rig_camera_class(mi)
    mi.register_sensor("btf_rig_camera", lambda p: cls(p))
