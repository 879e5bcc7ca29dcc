"""The Mitsuba scene of a rig photo: the holder, its frame and targets, the subject (the
samples' heightfield meshes with the SVBRDF, the ColorChecker, the Spectralon or the handheld
target board) and the light (the LED spot, the ceiling modeling light, stray light), built once
per (variant, scene, rig, subject, lighting, view, materials) and cached (``build_scene``).
"""
from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from twin.colorimetry import colorchecker_rgb, colorchecker_spectra, illuminant, illuminant_rgb
from twin.simulator.optics import camera_pose, instrument_pose
from twin.simulator.scene import Scene, colorchecker_layout, frame_targets, slot_placement, target_pose


def transform(mi, M):
    """A 4x4 numpy matrix as a Mitsuba ScalarTransform4f."""
    return mi.ScalarTransform4f(np.asarray(M, float).tolist())


def frame_matrix(C=None, R=None, scale=(1.0, 1.0, 1.0), t=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4: world <- frame (R, C) <- translate t <- scale."""
    M = np.eye(4)
    if R is not None:
        M[:3, :3] = R
    if C is not None:
        M[:3, 3] = C
    S = np.diag([*scale, 1.0])
    S[:3, 3] = t
    return M @ S


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


RX180 = np.diag([1.0, -1.0, -1.0])


def led_profile(scene: Scene, rig, tan_theta) -> np.ndarray:
    """Relative intensity of the LED at off-axis angle theta (given as tan theta): on a plane
    facing the LED at its arm distance d, irradiance falls as 1 - drop (rho / rho_h)^2, rho =
    d tan theta the distance from the beam axis, rho_h the holder frame's half diagonal, drop =
    scene.led.flat_field or 2 x rig.light.flat_field_tolerance (+-2.5 % about the mean over the
    holder, thesis Fig. 3.3); the cos^3 of a point source on a plane is divided out."""
    led = scene.led
    drop = led.flat_field if led.flat_field is not None else 2 * rig.light.flat_field_tolerance
    d = rig.arms["light"].distance
    rho_h = rig.geometry.holder.frame_outer / 2 * math.sqrt(2)
    t2 = np.asarray(tan_theta, float) ** 2
    return np.clip(1 - drop * t2 * d * d / rho_h ** 2, 0.05, None) * (1 + t2) ** 1.5


def profile_texture(scene: Scene, rig, n: int = 256) -> np.ndarray:
    """(n, n) ``led_profile`` sampled at the texel centres of Mitsuba's spot texture, whose uv
    maps local directions as x/z = (2u - 1) tan(cutoff), y/z = (2v - 1) tan(cutoff)."""
    t = ((np.arange(n) + 0.5) / n * 2 - 1) * math.tan(scene.led.cutoff)
    tx, ty = np.meshgrid(t, t)
    return led_profile(scene, rig, np.hypot(tx, ty)).astype(np.float32)


def ceiling_radiance(scene: Scene) -> float:
    """Radiance (W m^-2 sr^-1, Y) of the ceiling rectangle giving scene.ceiling.irradiance at the
    holder centre: E = L x projected solid angle of a parallel rectangle centred overhead."""
    c = scene.ceiling
    A, B = c.size[0] / 2 / c.height, c.size[1] / 2 / c.height
    psa = 2 * (A / math.hypot(1, A) * math.atan(B / math.hypot(1, A)) + B / math.hypot(1, B) * math.atan(A / math.hypot(1, B)))
    return c.irradiance / psa


def _colour(mi, rgb):
    """An RGB reflectance (upsampled to a spectrum by Mitsuba in spectral variants)."""
    return {"type": "rgb", "value": [float(x) for x in np.broadcast_to(rgb, (3,))]}


def _emission(mi, spectrum_name: str, scale: float):
    if mi.is_spectral:
        wl, v = illuminant(spectrum_name)
        return {"type": "spectrum", "value": [(float(a), float(b * scale)) for a, b in zip(wl, v)]}
    return {"type": "rgb", "value": [float(x) * scale for x in illuminant_rgb(spectrum_name)]}


def _diffuse(mi, rgb, twosided=False):
    b = {"type": "diffuse", "reflectance": _colour(mi, rgb)}
    return {"type": "twosided", "bsdf": b} if twosided else b


def _bitmap(mi, arr, raw):
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(arr, np.float32)), "raw": raw,
            "filter_type": "bilinear", "wrap_mode": "clamp"}


def _heightfield_mesh(mi, rig, sample, bsdf):
    """Triangle mesh through the texel centres (metres), the outer ring moved onto the slot's
    edges so that slots tile the aperture; vertex normals from central differences."""
    centre, side = slot_placement(rig, sample.slot)
    n = sample.resolution
    g = (np.arange(n) + 0.5) * (side / n) - side / 2
    g[0], g[-1] = -side / 2, side / 2
    x, y = np.meshgrid(centre[0] + g, centre[1] + g)
    h = sample.maps["height"].astype(float)
    hy, hx = np.gradient(h, side / n)
    nrm = np.stack([-hx, -hy, np.ones_like(h)], -1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    uvc = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(uvc, uvc)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    props = mi.Properties()
    props["bsdf"] = bsdf
    mesh = mi.Mesh(sample.name, n * n, len(faces), props, has_vertex_normals=True, has_vertex_texcoords=True)
    p = mi.traverse(mesh)
    buf = lambda key, a: type(p[key])(np.ascontiguousarray(a).ravel())  # noqa: E731  (JIT or scalar buffers)
    p["vertex_positions"] = buf("vertex_positions", np.stack([x, y, h], -1).astype(np.float32))
    p["vertex_normals"] = buf("vertex_normals", nrm.astype(np.float32))
    p["vertex_texcoords"] = buf("vertex_texcoords", np.stack([u, v], -1).astype(np.float32))
    p["faces"] = buf("faces", faces.astype(np.uint32))
    p.update()
    return mesh


def _svbrdf(mi, maps):
    prm = np.stack([maps["specular"], maps["roughness"], maps["anisotropy"]], -1)
    t = maps["tangent"].astype(float)
    tan = np.stack([np.cos(2 * t), np.sin(2 * t), np.zeros_like(t)], -1)
    return mi.load_dict({"type": "btf_svbrdf", "albedo": _bitmap(mi, maps["albedo"], False),
                         "params": _bitmap(mi, prm, True), "tangent": _bitmap(mi, tan, True)})


def _scene_dict(mi, scene: Scene, rig, subject: str, lighting: str, target_view: int, materials=None):
    """``materials``: {sample name or 'spectralon': Mitsuba BSDF dict} replaces that subject's
    material; a sample given one becomes a flat square over its slot (the captured-BTF
    material carries the relief: twin.simulator.btf_bsdf)."""
    materials = materials or {}
    hold, geo = rig.geometry.holder, rig.geometry
    f = scene.frame
    ap, outer, lip, thick = hold.aperture / 2, hold.frame_outer / 2, f.lip, hold.frame_thickness
    d = {"type": "scene", "integrator": {"type": "path", "max_depth": scene.max_depth}}
    alu = {"type": "roughplastic", "distribution": "ggx", "alpha": f.roughness,
           "diffuse_reflectance": _colour(mi, f.albedo)}
    zc, hz = lip - thick / 2, thick / 2
    bars = [((ap + outer) / 2, 0, (outer - ap) / 2, outer), (-(ap + outer) / 2, 0, (outer - ap) / 2, outer),
            (0, (ap + outer) / 2, ap, (outer - ap) / 2), (0, -(ap + outer) / 2, ap, (outer - ap) / 2)]
    for i, (cx, cy, hx, hy) in enumerate(bars):
        d[f"frame{i}"] = {"type": "cube", "to_world": transform(mi, frame_matrix(scale=(hx, hy, hz), t=(cx, cy, zc))), "bsdf": alu}
    sa, sb = f.target_semi_axes
    for i, c in enumerate(frame_targets(scene)):
        side = i // 3
        M = frame_matrix(c + [0, 0, 1e-5], _rz(side * math.pi / 2 + math.pi / 2), (sa, sb, 1.0))
        d[f"target{i}"] = {"type": "disk", "to_world": transform(mi, M), "bsdf": _diffuse(mi, f.target_rgb)}
    d["platform"] = {"type": "disk", "to_world": transform(mi, frame_matrix([0, 0, lip - thick - 1e-4], scale=(geo.platform_radius,) * 3)),
                     "bsdf": _diffuse(mi, 0.03)}
    # black felt under the aperture: closes the cracks between samples (heights differ at slot edges)
    d["backing"] = {"type": "rectangle", "to_world": transform(mi, frame_matrix([0, 0, -2e-3], scale=(ap, ap, 1))), "bsdf": _diffuse(mi, 0.02)}
    bsdfs, meshes = {}, {}
    if subject in ("samples", "target"):
        for s in scene.samples:
            if s.name in materials:
                (cx, cy), side = slot_placement(rig, s.slot)
                bsdfs[s.name] = mi.load_dict(materials[s.name])
                d[f"sample_{s.slot}"] = meshes[s.name] = mi.load_dict(
                    {"type": "rectangle", "to_world": transform(mi, frame_matrix([cx, cy, 0.0], scale=(side / 2, side / 2, 1))),
                     "bsdf": bsdfs[s.name]})
                continue
            bsdfs[s.name] = _svbrdf(mi, s.maps)
            d[f"sample_{s.slot}"] = meshes[s.name] = _heightfield_mesh(mi, rig, s, bsdfs[s.name])
    elif subject == "colorchecker":
        cc = scene.colorchecker
        d["card"] = {"type": "rectangle", "to_world": transform(mi, frame_matrix(scale=(3 * cc.pitch + 4e-3, 2 * cc.pitch + 4e-3, 1))),
                     "bsdf": _diffuse(mi, cc.card_albedo)}
        if mi.is_spectral:
            wl, refl = colorchecker_spectra(cc.reference)
            wl_x = np.concatenate([[360.0], wl, [830.0]])
            refl = np.concatenate([refl[:, :1], refl, refl[:, -1:]], 1)
            albedo = [{"type": "spectrum", "value": [(float(a), float(b)) for a, b in zip(wl_x, r)]} for r in refl]
        else:
            albedo = [_colour(mi, np.clip(c, 0, 1)) for c in colorchecker_rgb(cc.reference, scene.led.spectrum)]
        for i, (xy, alb) in enumerate(zip(colorchecker_layout(scene), albedo)):
            d[f"patch{i}"] = {"type": "rectangle", "to_world": transform(mi, frame_matrix([xy[0], xy[1], 2e-5], scale=(cc.patch / 2,) * 3)),
                              "bsdf": {"type": "diffuse", "reflectance": alb}}
    elif subject == "spectralon":
        sp = scene.spectralon
        refl = {"type": "spectrum", "value": sp.albedo} if mi.is_spectral else _colour(mi, sp.albedo)
        d["spectralon"] = {"type": "rectangle", "to_world": transform(mi, frame_matrix(scale=(sp.size / 2,) * 3)),
                           "bsdf": materials.get("spectralon", {"type": "diffuse", "reflectance": refl})}
    if subject == "target":
        t = scene.target
        C, R = camera_pose(rig, scene, t.camera_q)
        Twc = frame_matrix(C, R)
        Twb = Twc @ target_pose(scene, rig, target_view)
        hx, hy = t.board_half_size()
        d["board"] = {"type": "cube", "to_world": transform(mi, Twb @ frame_matrix(scale=(hx, hy, 1.5e-3), t=(0, 0, 1.5e-3))),
                      "bsdf": _diffuse(mi, 0.85, True)}
        for i, p in enumerate(t.object_points()):
            M = Twb @ frame_matrix([p[0], p[1], -1e-5], RX180, (t.diameter / 2,) * 3)
            d[f"circle{i}"] = {"type": "disk", "to_world": transform(mi, M), "bsdf": _diffuse(mi, 0.03, True)}
    if lighting == "led":
        led = scene.led
        intensity = led.irradiance * rig.arms["light"].distance ** 2
        d["led"] = {"type": "spot", "intensity": _emission(mi, led.spectrum, intensity),
                    "cutoff_angle": math.degrees(led.cutoff), "beam_width": math.degrees(led.cutoff) * 0.97,
                    "texture": _bitmap(mi, profile_texture(scene, rig)[..., None], True)}
    elif lighting == "ceiling":
        c = scene.ceiling
        M = frame_matrix([0, 0, c.height], RX180, (c.size[0] / 2, c.size[1] / 2, 1.0))
        d["ceiling"] = {"type": "rectangle", "to_world": transform(mi, M),
                        "emitter": {"type": "area", "radiance": _emission(mi, c.spectrum, ceiling_radiance(scene))}}
    if scene.stray_radiance > 0:
        d["stray"] = {"type": "constant", "radiance": _emission(mi, scene.led.spectrum, scene.stray_radiance)}
    return d, bsdfs, meshes


@dataclass
class Built:
    scene: object
    params: object
    bsdfs: dict  # sample name -> the SVBRDF object its mesh renders with
    meshes: dict  # sample name -> its heightfield mesh
    keep: tuple  # the scene and rig the key's ids refer to


_CACHE: "OrderedDict[tuple, Built]" = OrderedDict()
_CACHE_SIZE = 3


def build_scene(mi, scene: Scene, rig, subject, lighting, target_view, materials=None) -> Built:
    """The loaded Mitsuba scene of a subject under a lighting (``_scene_dict``), cached (the last
    few builds); ``mi`` from ``use_variant``."""
    # keyed on the objects themselves (kept alive by the entry), not only on the hashes: a scene
    # edited with dataclasses.replace keeps its sha256 but must not reuse a stale build
    view_key = json.dumps(target_view, sort_keys=True) if isinstance(target_view, dict) else target_view
    key = (mi.variant(), id(scene), scene.sha256, id(rig), subject, lighting, view_key if subject == "target" else 0,
           repr(sorted((materials or {}).items())))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    d, bsdfs, meshes = _scene_dict(mi, scene, rig, subject, lighting, target_view, materials)
    ms = mi.load_dict(d)
    b = Built(ms, mi.traverse(ms), bsdfs, meshes, (scene, rig))
    _CACHE[key] = b
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return b


def set_led_pose(b: Built, mi, scene, rig, q):
    """Move the LED spot of a built scene (if it has one) to its true pose for joint vector q."""
    if "led.to_world" in b.params:
        L, R = instrument_pose(rig, scene, q, "light")
        b.params["led.to_world"] = transform(mi, frame_matrix(L, R))
        b.params.update()

