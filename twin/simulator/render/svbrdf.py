"""``btf_svbrdf``: the twin's spatially varying BSDF of the samples.

Diffuse albedo + Schlick-Fresnel anisotropic GGX with a per-texel tangent map; the ground truth
(twin.simulator.render.truth.true_reflectance) evaluates the same object.
"""
from __future__ import annotations


def svbrdf_class(mi):
    """The BSDF class for the current Mitsuba variant (defined after mi.set_variant)."""
    import drjit as dr

    class SVBRDF(mi.BSDF):
        """f = albedo (1 - F0) / pi + F(h) D(h) G(wi, wo) / (4 cos_i cos_o): GGX (Smith G,
        visible-normal sampling) with alpha = roughness across and roughness (1 - anisotropy)
        along the tangent; F Schlick from F0 = specular (F = 0 where F0 = 0). Textures: ``albedo`` (RGB),
        ``params`` (raw: specular, roughness, anisotropy), ``tangent`` (raw: cos 2t, sin 2t, 0,
        t the thread angle from the world +x axis projected on the surface). One-sided."""

        def __init__(self, props):
            super().__init__(props)
            self.albedo, self.params, self.tangent = props["albedo"], props["params"], props["tangent"]
            d = mi.BSDFFlags.DiffuseReflection | mi.BSDFFlags.FrontSide
            g = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.FrontSide | mi.BSDFFlags.Anisotropic
            self.m_components = [d, g]
            self.m_flags = d | g

        def _state(self, ctx, si, active):
            """Everything a call needs from the textures, looked up once per call."""
            p = self.params.eval_3(si, active)
            t = self.tangent.eval_3(si, active)
            a = self.albedo.eval(si, active)
            f0 = p.x
            # thread direction: angle t from the world +x axis projected on the shading plane
            # (continuous across triangles, unlike dp/du: no faceted highlights, no dependence
            # on which of two triangles sharing an edge a ray is reported to hit), as cos/sin of
            # t + phi without trigonometric calls: (cos 2t, sin 2t) -> half angle with cos t >= 0
            # (the GGX lobe is symmetric under tangent -> -tangent), phi the angle of the world
            # +x axis in the shading frame
            r = dr.maximum(dr.sqrt(dr.fma(t.x, t.x, t.y * t.y)), 1e-12)
            c2 = dr.clip(t.x / r, -1, 1)
            ct = dr.sqrt(dr.maximum(0.5 * (1 + c2), 0))
            st = dr.mulsign(dr.sqrt(dr.maximum(0.5 * (1 - c2), 0)), t.y)
            fx, fy = si.sh_frame.s.x, si.sh_frame.t.x
            rf = dr.rsqrt(dr.maximum(dr.fma(fx, fx, fy * fy), 1e-30))
            cp, sp = fx * rf, fy * rf
            c, s = ct * cp - st * sp, st * cp + ct * sp
            alpha = dr.maximum(p.y, 1e-3)
            distr = mi.MicrofacetDistribution(mi.MicrofacetType.GGX, dr.maximum(alpha * (1 - p.z), 1e-3), alpha, True)
            dif = ctx.is_enabled(mi.BSDFFlags.DiffuseReflection, 0)
            glo = ctx.is_enabled(mi.BSDFFlags.GlossyReflection, 1)
            wd = (1 - f0) * dr.mean(a)
            cos_i = mi.Frame3f.cos_theta(si.wi)
            ws = dr.select(f0 > 0, f0 + (1 - f0) * dr.power(1 - dr.clip(cos_i, 0, 1), 5), 0.0)
            ps = dr.clip(ws / dr.maximum(ws + wd, 1e-8), 0.05, 0.95)
            if not dif:
                ps = mi.Float(1.0)
            if not glo:
                ps = mi.Float(0.0)
            return f0, c, s, distr, ps, a, dif, glo

        @staticmethod
        def _rot(v, c, s):  # shading frame -> tangent-aligned frame
            return mi.Vector3f(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)

        @staticmethod
        def _unrot(v, c, s):
            return mi.Vector3f(c * v.x - s * v.y, s * v.x + c * v.y, v.z)

        def _eval_pdf(self, ctx, si, wo, active, st=None):
            f0, c, s, distr, ps, a, dif, glo = self._state(ctx, si, active) if st is None else st
            cos_i, cos_o = mi.Frame3f.cos_theta(si.wi), mi.Frame3f.cos_theta(wo)
            active = active & (cos_i > 0) & (cos_o > 0)
            wi_t, wo_t = self._rot(si.wi, c, s), self._rot(wo, c, s)
            h = dr.normalize(wi_t + wo_t)
            val = mi.Spectrum(0.0)
            if dif:
                val += a * ((1 - f0) * dr.inv_pi * cos_o)
            if glo:
                # F0 = 0 is index 1: no Fresnel reflection at any angle (Schlick's grazing term
                # alone would add a lobe to the ``lambertian`` kind: 11 % at 8.6 deg light elevation)
                F = dr.select(f0 > 0, f0 + (1 - f0) * dr.power(1 - dr.clip(dr.dot(wi_t, h), 0, 1), 5), 0.0)
                val += mi.Spectrum(F * distr.eval(h) * distr.G(wi_t, wo_t, h) / (4 * cos_i))
            pdf = (1 - ps) * mi.warp.square_to_cosine_hemisphere_pdf(wo)
            pdf += ps * distr.pdf(wi_t, h) / (4 * dr.abs(dr.dot(wo_t, h)))
            return dr.select(active, val, 0.0), dr.select(active, pdf, 0.0)

        def eval(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)[0]

        def pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            return self._eval_pdf(ctx, si, wo, active)

        def sample(self, ctx, si, sample1, sample2, active=True):
            st = self._state(ctx, si, active)
            _, c, s, distr, ps = st[:5]
            glossy = sample1 < ps
            wo_d = mi.warp.square_to_cosine_hemisphere(sample2)
            wi_t = self._rot(si.wi, c, s)
            m, _ = distr.sample(wi_t, sample2)
            wo_g = self._unrot(mi.reflect(wi_t, m), c, s)
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = dr.select(glossy, wo_g, wo_d)
            bs.eta = 1.0
            bs.sampled_component = dr.select(glossy, mi.UInt32(1), mi.UInt32(0))
            bs.sampled_type = dr.select(glossy, mi.UInt32(+mi.BSDFFlags.GlossyReflection),
                                        mi.UInt32(+mi.BSDFFlags.DiffuseReflection))
            val, pdf = self._eval_pdf(ctx, si, bs.wo, active, st)
            bs.pdf = pdf
            ok = active & (pdf > 0) & (mi.Frame3f.cos_theta(si.wi) > 0)
            return bs, dr.select(ok, val / dr.maximum(pdf, 1e-20), 0.0)

        def to_string(self):
            return "SVBRDF[]"

    return SVBRDF


def register(mi):
    """Register ``btf_svbrdf`` for the current variant."""
    cls = svbrdf_class(mi)
    mi.register_bsdf("btf_svbrdf", lambda p: cls(p))
