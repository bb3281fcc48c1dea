"""Rendering the texture: Mitsuba's differentiable albedo render and the fast fragment lookup,
plus physically lit previews.

Two ways to render the optimized texture ``(H, W, 3)`` from a view, both differentiable
with respect to the texture:

(a) :meth:`TextureRenderer.render_mitsuba`: Mitsuba renders the unlit albedo with the
    ``sb_fragments`` integrator (several jittered samples per pixel, box filter, so
    antialiased), the texture tensor enters the scene's bitmap through ``dr.wrap`` and the
    gradients flow back through Mitsuba's AD;
(b) :func:`sample_texture` / :func:`render_from_fragments`: lookup of the texture at the
    precomputed fragments (pixel-centre UVs) in torch. Identical to Mitsuba's bitmap lookup
    (same texel centres, the scene's ``filter_type`` and ``wrap_mode``), without antialiasing;
    (b') :func:`render_supersampled`: the same lookup at k×k sub-pixel fragments per pixel,
    averaged (config ``supersample``): Mitsuba's render with a stratified, non-jittered k×k
    sampler, so the same footprint and fractional coverage as (a), still deterministic.

Owns turning a texture into pixels (fragment lookup, Mitsuba AD render, lit previews);
it must not choose views or compute losses.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..scene.mesh import MeshData
from ..scene.scene import FILTER_TYPES, WRAP_MODES
from ..scene.views import Views

TEXTURE_KEY = "mesh.bsdf.reflectance.data"
#: Background of the renders: white (excluded from the loss; seen only by VGG's receptive field).
BACKGROUND = 1.0


def _mi():
    # Local: Mitsuba is imported only after variant.choose_variant() picked the variant, and
    # the plugins can only be registered once one is set.
    import mitsuba as mi

    from . import plugins

    plugins.register()
    return mi


def look_at(origin: np.ndarray, target: np.ndarray, up: np.ndarray):
    mi = _mi()
    return mi.ScalarTransform4f().look_at(origin=[float(x) for x in origin],
                                          target=[float(x) for x in target],
                                          up=[float(x) for x in up])


def window_camera(fov: float, res: int, window) -> tuple[float, float, float]:
    """(x fov in degrees, principal point offset x, y) of a camera whose film of the window's
    size sees exactly the pixels ``window`` ``((y0, y1), (x0, x1))`` of a ``res``² view with
    horizontal field of view ``fov`` (degrees): the pixel size is the view's, and the
    principal point offset (Mitsuba: in units of the film's size) moves the film's centre to
    the window's."""
    (y0, y1), (x0, x1) = window
    h, w = y1 - y0, x1 - x0
    half = math.tan(math.radians(fov) / 2) * w / res
    return (math.degrees(2 * math.atan(half)), (x0 + w / 2 - res / 2) / w,
            (y0 + h / 2 - res / 2) / h)


def _size(window) -> tuple[int, int]:
    (y0, y1), (x0, x1) = window
    return y1 - y0, x1 - x0


def mitsuba_mesh(mesh: MeshData, bsdf=None, name: str = "mesh"):
    """A ``mi.Mesh`` built from arrays (so XML and bare-mesh input render identically)."""
    mi = _mi()
    props = mi.Properties()
    if bsdf is not None:
        props["bsdf"] = bsdf
    m = mi.Mesh(name, len(mesh.vertices), len(mesh.faces), props=props,
                has_vertex_normals=mesh.normals is not None, has_vertex_texcoords=True)
    p = mi.traverse(m)
    p["vertex_positions"] = mi.Float(np.ascontiguousarray(mesh.vertices, np.float32).ravel())
    p["faces"] = mi.UInt32(np.ascontiguousarray(mesh.faces, np.uint32).ravel())
    p["vertex_texcoords"] = mi.Float(np.ascontiguousarray(mesh.uvs, np.float32).ravel())
    if mesh.normals is not None:
        p["vertex_normals"] = mi.Float(np.ascontiguousarray(mesh.normals, np.float32).ravel())
    p.update()
    return m


def with_occluders(shapes: dict, mesh: MeshData, albedo: float = 0.5) -> dict:
    """``shapes`` (a scene dict's entries) plus ``mesh.occluders`` (a multi-shape scene's
    untextured shapes, scene/shapes.py) as key ``occluders``: grey diffuse."""
    if mesh.occluders is None:
        return shapes
    bsdf = _mi().load_dict({"type": "diffuse", "reflectance": {"type": "rgb", "value": albedo}})
    return {**shapes, "occluders": mitsuba_mesh(mesh.occluders, bsdf, name="occluders")}


def _bitmap(texture: np.ndarray, raw: bool = True, filter_type: str = "bilinear",
            wrap_mode: str = "repeat"):
    mi = _mi()
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(texture, np.float32)),
            "raw": raw, "filter_type": filter_type, "wrap_mode": wrap_mode}


class TextureRenderer:
    """The stylization's Mitsuba scene: the mesh, an ``sb_fragments`` integrator, two sensors.

    The scene's sensor renders fragments (1 sample at the pixel centre, box filter) and is
    re-posed per view; the differentiable render uses one sensor per view
    (:meth:`ad_sensor`: ``spp`` jittered samples, box filter, so antialiased).
    ``filter_type``/``wrap_mode``: the scene's bitmap settings (:data:`FILTER_TYPES`,
    :data:`WRAP_MODES`), given to the bitmap plugin.
    """

    def __init__(self, mesh: MeshData, views: Views, texture: np.ndarray | None = None,
                 background: float = 0.0, *, filter_type: str = "bilinear",
                 wrap_mode: str = "repeat") -> None:
        mi = _mi()
        self.views = views
        self.mesh = mesh
        res = views.resolution
        tex = texture if texture is not None else np.full((4, 4, 3), 0.5, np.float32)
        bsdf = mi.load_dict({"type": "diffuse", "reflectance": _bitmap(
            tex, filter_type=filter_type, wrap_mode=wrap_mode)})

        def sensor(sampler, view=0):
            film = {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"},
                    "pixel_format": "rgb", "sample_border": False}
            return {"type": "perspective", "fov": views.fov, "fov_axis": "x",
                    "to_world": look_at(views.origins[view], views.center, views.ups[view]),
                    "film": film, "sampler": sampler}

        self._sensor_dict = sensor
        # One sensor per kind of sampler for the differentiable render, re-posed and re-cropped
        # for each view (ad_sensor). mi.render's backward pass re-renders with the sensor it was
        # given, so it must run before the next render poses that sensor elsewhere (as
        # render_mitsuba's contract says). A sensor per view kept each view's film: ~8 MiB a
        # view at 512², 2 GiB more over the paper preset's 250 views.
        self._ad_sensors: dict[tuple, list] = {}
        self.scene = mi.load_dict(with_occluders({
            "type": "scene",
            "integrator": {"type": "sb_fragments", "background": background},
            "frag_sensor": sensor({"type": "stratified", "sample_count": 1, "jitter": False}),
            "mesh": mitsuba_mesh(mesh, bsdf),
        }, mesh))
        self.params = mi.traverse(self.scene)
        if mesh.occluders is not None:  # its registry id, as the shape_id AOV writes it
            import drjit as dr

            target = next(sh for sh in self.scene.shapes() if sh.id() == "mesh")
            self._mesh_id = float(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(target))[0])
        self._view = 0
        self._shape_ids: set[int] | None = None

    def set_view(self, i: int) -> None:
        """Pose the fragment sensor (sensor 0) at view ``i``."""
        if i == self._view:
            return
        t = look_at(self.views.origins[i], self.views.center, self.views.ups[i])
        self.params["frag_sensor.to_world"] = t
        self.params.update()
        self._view = i

    def ad_sensor(self, i: int, centered: bool = False, window=None, grid: int = 0):
        """The sensor of the differentiable render posed at view ``i``; ``window`` ``(rows,
        cols)`` slices (window.py): a film of the window's size whose pixels are those of the
        view's (:func:`window_camera`); ``grid`` k > 0: a stratified, non-jittered k×k
        sampler (the sub-cell centres ``(a + 0.5) / k``). One sensor per sampler kind,
        re-posed by each call: render with it (and run the backward pass) before the next
        call."""
        res = self.views.resolution
        win = ((0, res), (0, res)) if window is None else \
            tuple((int(s.start), int(s.stop)) for s in window)
        kind = (centered, grid)
        mi = _mi()
        if kind not in self._ad_sensors:
            sampler = ({"type": "stratified", "sample_count": grid * grid, "jitter": False}
                       if grid else
                       {"type": "stratified", "sample_count": 1, "jitter": False} if centered
                       else {"type": "independent", "sample_count": 4})
            sensor = mi.load_dict(self._sensor_dict(sampler, i))
            self._ad_sensors[kind] = [sensor, mi.traverse(sensor), None]
        entry = self._ad_sensors[kind]
        sensor, params, posed = entry
        if posed != (i, win):
            (y0, y1), (x0, x1) = win
            params["to_world"] = look_at(self.views.origins[i], self.views.center,
                                         self.views.ups[i])
            if posed is None or _size(posed[1]) != _size(win):  # a literal: new kernels
                params["film.size"] = mi.ScalarVector2u(x1 - x0, y1 - y0)
            fov, ppx, ppy = window_camera(self.views.fov, res, win)
            # Opaque values: moving a window of the same size compiles no kernel (a film crop
            # offset is a literal of the kernels, and a touch-up draws a new part each step).
            params["x_fov"] = mi.Float(fov)
            params["principal_point_offset_x"] = mi.Float(ppx)
            params["principal_point_offset_y"] = mi.Float(ppy)
            params.update()
            entry[2] = (i, win)
        return sensor

    def fragments(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """Pixel-centre UVs ``(R, R, 2)`` float32 and coverage ``(R, R)`` bool of view ``i``."""
        mi = _mi()
        self.set_view(i)
        img = np.array(mi.render(self.scene, sensor=0, spp=1, seed=0))
        uv = img[..., 3:5].astype(np.float32)
        mask = img[..., 5] > 0.5
        if self.mesh.occluders is not None:  # only the stylized mesh's pixels are fragments
            mask &= img[..., 6] == self._mesh_id
        uv[~mask] = 0.0
        return uv, mask

    def render_mitsuba(self, texture: torch.Tensor, view: int, spp: int = 4,
                       seed: int = 0, centered: bool = False,
                       seed_grad: int | None = None,
                       window=None, grid: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable antialiased albedo render through Mitsuba (path (a)).

        Args:
            texture: ``(H, W, 3)`` float32 torch tensor in [0, 1] (sRGB values, used raw).
            view: view index; spp: jittered samples per pixel; seed: sampler seed.
            centered: render 1 sample at each pixel centre (the fragment sensor) instead.
            seed_grad: sampler seed of the backward pass; ``None`` (the optimization's
                choice) lets Mitsuba derive one from ``seed`` (``mi.sample_tea_32(seed,
                1)[0]``). Mitsuba refuses ``seed_grad == seed``: the jittered samples of the
                backward pass are always another set than the forward pass's, so the
                gradient is exactly that of the render with seed ``seed_grad`` and an unbiased
                estimate of the gradient of the *expected* (fully antialiased) render, not the
                gradient of the returned noisy image. The centred render has no randomness:
                there it is the exact gradient of the returned image.
            window: ``(rows, cols)`` slices of the view (window.py) to render, or ``None`` for
                the whole view. Only those pixels are sampled (:func:`window_camera`); a centred
                render of a window equals the window of the whole centred render.
            grid: k > 0 renders k×k samples per pixel at the sub-cell centres (stratified,
                not jittered; ``spp`` is ignored): no randomness either, the reference of
                :func:`render_supersampled`.

        Returns:
            ``(rgb (h, w, 3), coverage (h, w))`` (the window's size, ``R × R`` by default);
            rgb is premultiplied (background 0), coverage
            in [0, 1] is the antialiased silhouette. Gradients flow to ``texture``.

        Call ``backward()`` on a loss of this render before the next ``render_mitsuba`` call:
        Mitsuba's backward pass re-renders the scene with the texture parameter as it is at
        that time, and the next call replaces it (the optimizer backpropagates per view).
        """
        import drjit as dr  # local: see _mi()

        mi = _mi()
        scene, params = self.scene, self.params
        sensor = self.ad_sensor(view, centered, window, grid)

        @dr.wrap(source="torch", target="drjit")
        def _render(tex, spp, seed, seed_grad):
            params[TEXTURE_KEY] = tex
            params.update()
            return mi.render(scene, params, sensor=sensor, spp=spp, seed=seed,
                             seed_grad=seed_grad)

        # seed_grad 0 = Mitsuba derives a decorrelated backward seed from ``seed``.
        n = grid * grid if grid else 1 if centered else spp
        out = _render(texture.contiguous(), n, seed,
                      0 if seed_grad is None else int(seed_grad))
        return out[..., :3], out[..., 5]


def wrap_index(i: torch.Tensor, n: int, wrap_mode: str = "repeat") -> torch.Tensor:
    """Integer texel indices ``i`` (any shape, int64) wrapped into ``[0, n)`` as Mitsuba's
    bitmap (Dr.Jit's texture) does: ``repeat`` (modulo), ``mirror`` (period ``2n``, reflected:
    ``-1 → 0``, ``n → n - 1``) or ``clamp`` (to the edge texel)."""
    if wrap_mode == "repeat":
        return torch.remainder(i, n)
    if wrap_mode == "clamp":
        return i.clamp(0, n - 1)
    if wrap_mode == "mirror":
        i = torch.remainder(i, 2 * n)
        return torch.where(i >= n, 2 * n - 1 - i, i)
    raise ValueError(f"wrap_mode must be one of {WRAP_MODES}, got {wrap_mode!r}")


def sample_nearest(labels: torch.Tensor, uv: torch.Tensor, mask: torch.Tensor,
                   fill: int = -1, wrap_mode: str = "repeat") -> torch.Tensor:
    """Integer texture ``(H, W)`` sampled at the texel under each fragment → ``(R, R)``
    (UVs outside [0, 1] wrapped with the scene's ``wrap_mode``, :func:`render.wrap_index`)."""
    h, w = labels.shape
    col = wrap_index(torch.floor(uv[..., 0] * w).long(), w, wrap_mode)
    row = wrap_index(torch.floor(uv[..., 1] * h).long(), h, wrap_mode)
    out = labels[row, col]
    return torch.where(mask, out, torch.full_like(out, fill))


def _bilinear_taps(uv: torch.Tensor, h: int, w: int, *, filter_type: str = "bilinear",
                   wrap_mode: str = "repeat"):
    """Texel indices and weights of Mitsuba's bitmap lookup: ``(xs, ys, wx, wy)``, tuples of
    2 taps per axis (``bilinear``: texel centres at ``(i + 0.5) / w``) or of 1 (``nearest``:
    texel ``floor(u·w)``, weight 1), indices wrapped by :func:`wrap_index`."""
    if filter_type == "nearest":
        x0 = torch.floor(uv[..., 0] * w).long()
        y0 = torch.floor(uv[..., 1] * h).long()
        one = torch.ones(x0.shape, dtype=uv.dtype, device=uv.device)
        return (wrap_index(x0, w, wrap_mode),), (wrap_index(y0, h, wrap_mode),), (one,), (one,)
    if filter_type != "bilinear":
        raise ValueError(f"filter_type must be one of {FILTER_TYPES}, got {filter_type!r}")
    x = uv[..., 0] * w - 0.5
    y = uv[..., 1] * h - 0.5
    x0 = torch.floor(x)
    y0 = torch.floor(y)
    fx, fy = x - x0, y - y0
    x0 = x0.long()
    y0 = y0.long()
    xs = (wrap_index(x0, w, wrap_mode), wrap_index(x0 + 1, w, wrap_mode))
    ys = (wrap_index(y0, h, wrap_mode), wrap_index(y0 + 1, h, wrap_mode))
    wx = (1 - fx, fx)
    wy = (1 - fy, fy)
    return xs, ys, wx, wy


def sample_texture(texture: torch.Tensor, uv: torch.Tensor, *, filter_type: str = "bilinear",
                   wrap_mode: str = "repeat") -> torch.Tensor:
    """Texture lookup at UVs, differentiable w.r.t. ``texture`` (path (b)).

    Args:
        texture: ``(H, W, C)`` float tensor.
        uv: ``(..., 2)`` float UVs in Mitsuba's convention (``v`` down the image).
        filter_type: ``bilinear`` or ``nearest``; wrap_mode: ``repeat``, ``mirror`` or
            ``clamp`` for UVs outside [0, 1]: the scene's bitmap settings
            (:attr:`sb_mitsuba.scene.scene.SceneInput.filter_type`), Mitsuba's defaults by default.

    Returns:
        ``(..., C)`` sampled values, identical to Mitsuba's bitmap lookup with those settings.
    """
    h, w, c = texture.shape
    xs, ys, wx, wy = _bilinear_taps(uv.to(texture.dtype), h, w, filter_type=filter_type,
                                    wrap_mode=wrap_mode)
    flat = texture.reshape(h * w, c)
    out = 0
    for j in range(len(ys)):
        for i in range(len(xs)):
            idx = ys[j] * w + xs[i]
            out = out + flat[idx.reshape(-1)].reshape(*idx.shape, c) * (wx[i] * wy[j])[..., None]
    return out


def used_texel_mask(uv: torch.Tensor | np.ndarray, mask: torch.Tensor | np.ndarray,
                    h: int, w: int, *, filter_type: str = "bilinear",
                    wrap_mode: str = "repeat") -> np.ndarray:
    """``(h, w)`` bool: texels that the lookups (:func:`sample_texture` with the same
    ``filter_type`` and ``wrap_mode``) of the covered fragments touch."""
    uv = torch.as_tensor(np.asarray(uv, np.float32) if isinstance(uv, np.ndarray) else uv)
    mask = torch.as_tensor(mask).bool()
    uv = uv[mask].float()
    used = torch.zeros(h * w, dtype=torch.bool)
    if len(uv):
        xs, ys, wx, wy = _bilinear_taps(uv, h, w, filter_type=filter_type, wrap_mode=wrap_mode)
        for j in range(len(ys)):
            for i in range(len(xs)):
                used[ys[j] * w + xs[i]] = True
    return used.reshape(h, w).numpy()


def render_from_fragments(texture: torch.Tensor, uv: torch.Tensor, mask: torch.Tensor,
                          background: float | torch.Tensor = 0.0, *,
                          filter_type: str = "bilinear",
                          wrap_mode: str = "repeat") -> torch.Tensor:
    """Render a view from its fragments: ``(R, R, C)``, background where ``mask`` is False;
    ``filter_type``/``wrap_mode``: the scene's bitmap settings (:func:`sample_texture`).

    Only the covered pixels are looked up (and, backwards, scattered into the texture): the
    bundled meshes cover ~25 % of a view, so this is ~4× less gather/scatter than sampling
    every pixel, with the same values (a covered pixel is its lookup, bit for bit).
    """
    dev, c = texture.device, texture.shape[-1]
    mask = torch.as_tensor(mask).bool()
    # Covered pixel indices, found where the mask lives (the CPU for fragments), then moved:
    # the gather and scatter below then have data-independent shapes on the texture's device.
    idx = torch.nonzero(mask.reshape(-1).cpu()).flatten().to(dev)
    vals = sample_texture(texture, uv.to(dev).reshape(-1, uv.shape[-1])[idx],
                          filter_type=filter_type, wrap_mode=wrap_mode)
    out = torch.empty(*mask.shape, c, dtype=texture.dtype, device=dev)
    out[...] = torch.as_tensor(background, dtype=texture.dtype, device=dev)
    return out.reshape(-1, c).index_put((idx,), vals).reshape(*mask.shape, c)


def render_supersampled(texture: torch.Tensor, uv: torch.Tensor, mask: torch.Tensor, k: int,
                        background: float | torch.Tensor = 0.0, *,
                        filter_type: str = "bilinear",
                        wrap_mode: str = "repeat") -> torch.Tensor:
    """Render a view from k×k sub-pixel fragments per pixel, averaged: ``(h, w, C)``.

    ``uv`` ``(k·h, k·w, 2)`` and ``mask`` ``(k·h, k·w)`` bool are the fragments of a k·R film
    with the view's camera, whose pixel centres are the sub-cell centres ``(a + 0.5) / k``
    (a = 0 … k − 1) of the R film's pixels. Each pixel is the mean of its k² lookups with the
    misses at 0 (premultiplied) plus ``(1 − coverage)·background``, coverage the fraction of
    its sub-pixels on the mesh: Mitsuba's box-filtered render with a stratified, non-jittered
    k×k sampler composited over ``background`` (tests/test_render.py). Differentiable w.r.t.
    ``texture``; deterministic (no sampling).
    """
    kh, kw = mask.shape
    if kh % k or kw % k or tuple(uv.shape[:2]) != (kh, kw):
        raise ValueError(f"render_supersampled: uv {tuple(uv.shape)} and mask {(kh, kw)} must "
                         f"share a shape that is a multiple of k = {k}")
    sub = render_from_fragments(texture, uv, mask, 0.0, filter_type=filter_type,
                                wrap_mode=wrap_mode)
    h, w, c = kh // k, kw // k, sub.shape[-1]
    rgb = sub.reshape(h, k, w, k, c).mean((1, 3))
    cov = torch.as_tensor(mask).to(rgb.device, rgb.dtype).reshape(h, k, w, k).mean((1, 3))
    return rgb + (1 - cov)[..., None] * torch.as_tensor(background, dtype=rgb.dtype,
                                                         device=rgb.device)


# --------------------------------------------------------------------------------------
# Physically lit previews
# --------------------------------------------------------------------------------------


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(np.float32)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0, None)
    y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(y, 0, 1).astype(np.float32)


def render_lit(mesh: MeshData, texture: np.ndarray, views: Views, spp: int = 64,
               seed: int = 0, progress=None, *, filter_type: str = "bilinear",
               wrap_mode: str = "repeat") -> list[np.ndarray]:
    """Path-traced previews: sRGB ``(R, R, 3)`` float32 images in [0, 1], one per view.

    Diffuse BSDF with the (sRGB → linear) texture (looked up with the scene's bitmap
    ``filter_type``/``wrap_mode``), a dim constant environment and a key light from above the
    camera's right shoulder; ``path`` integrator, ``spp`` samples.
    """
    mi = _mi()
    bsdf = mi.load_dict({"type": "diffuse", "reflectance": _bitmap(
        srgb_to_linear(texture), filter_type=filter_type, wrap_mode=wrap_mode)})
    res = views.resolution
    scene = mi.load_dict(with_occluders({
        "type": "scene",
        "integrator": {"type": "path", "max_depth": 4},
        "sensor": {"type": "perspective", "fov": views.fov, "fov_axis": "x",
                   "to_world": look_at(views.origins[0], views.center, views.ups[0]),
                   "film": {"type": "hdrfilm", "width": res, "height": res,
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": spp}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": 0.45}},
        "key": {"type": "directional", "direction": [0.0, 0.0, 0.0],
                "irradiance": {"type": "rgb", "value": 2.2}},
        "mesh": mitsuba_mesh(mesh, bsdf),
    }, mesh))
    params = mi.traverse(scene)
    out = []
    for i in range(len(views)):
        o = views.origins[i] - views.center
        fwd = -o / np.linalg.norm(o)
        right = np.cross(fwd, views.ups[i])
        right /= max(np.linalg.norm(right), 1e-9)
        light_dir = fwd - 0.6 * views.ups[i] + 0.5 * right  # light travels from upper right
        params["sensor.to_world"] = look_at(views.origins[i], views.center, views.ups[i])
        params["key.to_world"] = mi.ScalarTransform4f().look_at(
            origin=[0, 0, 0], target=[float(x) for x in light_dir], up=[0, 1, 0.01])
        params.update()
        img = np.array(mi.render(scene, spp=spp, seed=seed + i))
        out.append(linear_to_srgb(img[..., :3]))
        if progress is not None:
            progress(i + 1, len(views))
    return out
